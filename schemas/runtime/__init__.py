"""The runtime every process shares: the zenoh session, the one thread bridge, real-time
scheduling.

Unlike the rest of :mod:`schemas` (the contract: pure data, no zenoh, no asyncio), this
subpackage does I/O. It lives under ``schemas`` because the process packages may import only
``schemas`` and themselves. :mod:`schemas.runtime.bridge` documents each process's threads.
"""
