"""The tests' shared helpers: rigs and their values, module states made from a pose, the CLI
as a subprocess, bounded waits, and a running multi-process rig. Fixtures stay in
``tests/conftest.py``; what a test imports comes from here."""
