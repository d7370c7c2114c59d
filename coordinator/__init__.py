"""The coordinator: geometry, the tension QP, membership, estimation, the pose PID and the
coordinator process (``co3mandr coordinator run``)."""
