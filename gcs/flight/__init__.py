"""One flight: each vehicle's preparation steps (``sequence``), the mission that runs them
and the control loop (``mission``, its ``Bridge``), the built-in simulator's processes
(``sitl``), a restarted bridge's take-over (``resume``), and the assembly of links,
simulator, recording and bus into ``fly()`` (``assemble``) from ``gcs``'s arguments
(``options``; output paths checked in ``paths``). The summary of a flight is ``summary``,
and ``capacity`` says whether the machine held it.
"""
