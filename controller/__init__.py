"""The controller process: CLI, wiring, the machine, job store, operator socket, logs."""
