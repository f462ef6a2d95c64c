"""The MAVLink side of the bridge: links and their parsers (``link``), framing (``wire``),
the vehicles as MAVLink shows them (``fleet``, ``statustext``, ``timesync``), what the
bridge asks of them (``commands``, ``streams``, ``speedlimit``), MAVLink 2 signing
(``signing``), and mission time (``clock``; ``lockstep`` holds it to the simulator's).

Units are converted here: what leaves this room is metres, m/s and radians in the fleet's
frame. It imports no other room of ``gcs``.
"""
