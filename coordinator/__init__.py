"""The coordinator: geometry, the tension QP, membership, estimation, wrench sources and the CLI."""
