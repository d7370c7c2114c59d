"""One module's agent: its modes and tension loop (``core``, ``controller``), its hardware
backends (``hardware``, ``sim_hardware``) and its process (``service``)."""
