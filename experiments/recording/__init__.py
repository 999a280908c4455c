"""Rerun recordings of runs: the writer (a loop hook), the reader, the default blueprint and
the MuJoCo robot mirror."""

import os

# Rerun's SDK logs its file writer's failures (a full disk) to stderr itself, several lines before
# ours; the recorder reports them in its own one line instead (`writer.RunRecorder.close`). Set
# before rerun is first imported, which reads it once; a user's own RUST_LOG wins.
RERUN_LOG_FILTER = "warn,re_log_encoding=off,re_sdk=off,re_sdk_comms=off"
os.environ.setdefault("RUST_LOG", RERUN_LOG_FILTER)
