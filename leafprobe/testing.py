"""Test utilities that ship with leafprobe (they have tests of their own in tests/test_testing.py).

- :func:`fake_serial`: an autospecced stand-in for ``serial.Serial`` for unit tests of framing.
- :func:`make_test_scan`: a simulated scan in a temporary database, in the spirit of plantdb's
  ``dummy_db``.
"""

from __future__ import annotations
