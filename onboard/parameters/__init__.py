"""The flight software's tunables and the PARAM protocol's data: their specs (``spec.py``), the list of
them (``tunables.py``), their values over the settings (``table.py``) and where they are kept across
restarts (``store.py``). The MAVLink side is :mod:`onboard.mavlink.parameters`."""
