"""The loop executive: clocks, safety supervisor, configuration, telemetry sinks and the CLI."""
