"""The octovox benchmark suite behind ``python benchmarks/run.py``.

Modules:
    timing     compile-apart timing, median and spread of repeated runs, memory snapshots.
    machine    the machine description saved with every result (CPU, GPU, versions, date).
    workloads  what is measured: env steps/s per agent and env count, each subsystem alone, the
               bare-MJX physics ceiling, our PPO and Brax's PPO training our env.
    report     result JSON -> markdown tables in ``benchmarks/README.md`` and a steps/s PNG.
"""

SCHEMA = "octovox-bench/1"  # the "suite" key of every result JSON this suite writes
