"""The bench: benchmarks of the QP, the loop and the scale, the in-process harness, and
calibration over the sim's seeded placements and its scripted hand."""
