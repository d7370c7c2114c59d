"""The running rig as its users reach it: the launcher, the clients (operator, observer,
status line, teleop) and network namespaces."""
