"""Drivers: the ``Driver`` protocol, the URL registry and the sim / serial / CAN backends."""
