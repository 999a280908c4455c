"""Library functions behind the commands: a user can import and call them (`run_walk`, `run_compare`, ...)."""
