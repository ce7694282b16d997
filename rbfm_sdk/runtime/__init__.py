"""The closed-loop runtime: clocks, control loop, chunk buffer, planner worker, safety,
telemetry."""
