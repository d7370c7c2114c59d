"""The wire contract of co3mandr: messages and their encoding, key expressions, the catalog of
types, errors, the rig file, units, frames and the CAN protocol codecs.

Pure: no zenoh, no threads, no asyncio, no cryptography, and no other package of ours, so it
can be tested directly and a client in another language needs only this to read the wire.
"""

from schemas.errors import RigError, SchemaError

__all__ = ["RigError", "SchemaError"]
