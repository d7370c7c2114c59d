"""The wire contract of co3mandr: messages, key expressions, rig files and zenoh configuration.

Everything two processes must agree on lives here, free of zenoh and asyncio so it can be
tested directly and read by tools in any language.
"""

from schemas.errors import RigError, SchemaError

__all__ = ["RigError", "SchemaError"]
