"""Runs kept and seen: recording to MCAP, replay, the live Foxglove view and a run's plots."""
