"""The control loop: one planning tick every ts (``loop``, its settings in ``config``),
each vehicle's state predicted to when the setpoint acts (``predict``, ``nowcast``, the
response models ``response`` and ``response_flight``), the setpoints made safe
(``guard``), the tick's lateness judged (``pacing``), an operator's hold (``holding``),
and the setpoints sent and resent (``sending``). ``threads`` keeps BLAS to one thread.

It reads the fleet from :mod:`gcs.mavlink` and writes its series to :mod:`gcs.record`.
"""
