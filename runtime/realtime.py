"""Real-time scheduling for benchmarks and module computers (``--realtime``)."""

from __future__ import annotations

import os


def enable_realtime(priority: int = 80) -> list[str]:
    """Real-time scheduling at ``priority`` and locked memory, where the system permits (as
    ros2_control's controller manager does); returns a warning per thing it could not do.
    Call it before ``open_session``: zenoh's threads inherit the policy.

    SCHED_RR rather than SCHED_FIFO: a rig's processes and threads run at one priority, and
    under FIFO one of them runs until it blocks, so on a busy two-core machine the others
    starved for seconds (measured); RR shares the CPU between them. Never busy-wait in a
    process that runs with it."""
    import ctypes
    import ctypes.util

    warnings = []
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        warnings.append(f"SCHED_RR priority {priority} not permitted ({exc.strerror}); "
                        "running with normal scheduling (grant CAP_SYS_NICE or an rtprio limit)")
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        mcl_current, mcl_future = 1, 2
        if libc.mlockall(mcl_current | mcl_future) != 0:
            err = ctypes.get_errno()
            warnings.append(f"mlockall failed ({os.strerror(err)}); memory may be paged "
                            "(raise the memlock limit)")
    except OSError as exc:
        warnings.append(f"mlockall unavailable ({exc})")
    return warnings
