"""Recording sinks: every plan's trace, off the planning thread, to Rerun and MCAP."""
