"""rnnplan simulation side: SUMO, files, plots and the CLI.

Nothing here imports SUMO at import time; libsumo/traci are loaded when a
simulation starts, so the CLI's planner-only commands work without SUMO.
"""
