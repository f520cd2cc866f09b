"""The box's side of the wire: what the interface box does (the Python model of its firmware,
``firmware.py``), the emulators that serve it over a pseudo-terminal, TCP or a CAN bus, and
the C firmware's host build in this process (``cbox.py``, ``cfirmware.py``). The host's side
(the session, the transports, the URL backends) is the rest of :mod:`ecp210.drivers`."""
