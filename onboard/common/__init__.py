"""What the daemon, the crew's commands, the executor and the recorder all share:
the daemon's configuration model, the error roots, the mission event kinds and the
repeat limiter for logs. Standard library only (the CLI imports these at start-up).
"""
