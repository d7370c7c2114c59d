"""The simulated world: the model (``world``) and its process (``service``), the hardware
behind every agent's ``sim`` backend."""
