"""The mowerd process: composition root, its edges (clock, control socket and its
processes, sd_notify, logs, real-time scheduling) and the ``mowerd`` command line."""
