"""Test-wide setup: offscreen rendering chosen before mujoco is imported; Ctrl-C reachable in children."""

import os
import signal

os.environ.setdefault("MUJOCO_GL", "egl")

# A shell that starts a job in the background (`make test &`, nohup, some CI runners) leaves SIGINT
# ignored, and an ignored signal stays ignored across exec: every `rig ... sim` child a test stops with
# SIGINT would then run on. A Python-level handler is reset to the default at exec, so children get
# their KeyboardInterrupt back.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
