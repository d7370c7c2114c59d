"""CAN actuator protocols, pure (what an agent's driver and a drive agree on): the MIT motor
protocol, ODrive CANSimple, and the UDP carriage of CAN frames between the simulated drives and
the agents."""
