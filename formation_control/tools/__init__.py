"""What ``formation-control`` offers, built on the layers below.

In-process (no ROS): :mod:`.study` (``simulate``, ``compare``, ``report``). Over ROS 2:
:mod:`.run` (``run``, ``demo``: options, process supervision, the orchestrator),
:mod:`.record`, :mod:`.replay`, :mod:`.graph` and :mod:`.params_file` (``params``). The
tools may use every layer (core, ros, nodes, bag, analysis); nothing below imports them.
"""
