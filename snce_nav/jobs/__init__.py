"""The jobs that drive policies through the simulator: ``evaluate`` (closed-loop evaluation, in process or
through the ROS graph), ``collect`` (demonstration bags) and ``bench`` (throughput and start-up figures).

The command line only parses and dispatches to them; ``snce_nav.data`` stays a format library (bags in,
records out) and ``snce_nav.eval`` the metrics, reports and runners the jobs are made of. Each module
imports what its job needs when the job runs, so importing one costs little.
"""
