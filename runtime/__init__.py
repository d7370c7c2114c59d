"""What every process of a rig runs on: its zenoh sessions (:mod:`runtime.session`) and their
I/O (:mod:`runtime.bridge`), its threads (:mod:`runtime.threads`, which says which thread owns
what), its lifecycle (:mod:`runtime.lifecycle`), real-time scheduling, the backend registry,
the CAN-over-UDP interface of the emulated drives, and a secured rig's roles and access
control (:mod:`runtime.security`).

It imports :mod:`schemas` (the contract) and nothing else of ours; the process packages import
both.
"""
