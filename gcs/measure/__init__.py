"""Measurement tools, apart from the bridge's core: ``gcs bench`` (latency, CPU and
capacity against N), the bus benchmark, the degraded-link reliability runs and the
equivalence measurement. Each flies the bridge through its public interface
(:func:`gcs.flight.assemble.fly` or ``gcs`` as a process); nothing here is on a flight's path."""
