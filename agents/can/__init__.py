"""CAN actuator protocols (pure codecs), their device emulators, and the hardware backends
that drive a module's motor over python-can."""
