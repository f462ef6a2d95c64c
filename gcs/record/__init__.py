"""What is recorded and shown: the control loop's per-tick series (``flightlog``), the
rerun recording (``recording``, its layout ``blueprint``) and ``gcs review``
(``review``), the progress log (``progress``) and the terminal table (``table``).

It imports no other room of ``gcs``: the rooms above hand it arrays and events.
"""
