"""Devices: one interface (a ``typing.Protocol``) per device, several backends each.

``devices/<device>/base.py`` holds the Protocol and what it may raise; sibling modules hold the
backends (``sim.py`` the in-process digital twin, ``grbl.py``/``serial.py`` the real serial
drivers, ``rcom.py`` the same interface over an RCOM node). Callers only ever see the Protocol and
obtain a device from the factory in :mod:`leafprobe.devices.factory`, the only code that branches
on the configured backend.

Every device has ``connect()``/``close()`` and works as a context manager; a call before
``connect()`` raises :class:`~leafprobe.errors.DeviceNotConnectedError`. Units at this interface
are SI (metres, seconds, radians); backends convert at their own boundary.
"""
