"""Sweeps: many in-process runs over a grid of settings, on Dask, into one Parquet table.

Layout:
    keys      grid keys (scenario fields, link settings of both paths) → a changed Scenario
    grid      grid values (lists, START:STOP:STEP ranges), spec files, the grid's points
    plan      the resolved runs: run_id (hash of the resolved configuration), seed, flags
    worker    one batch of runs on a worker: metrics rows, error rows
    table     the results table (results.parquet), written atomically, read back to resume
    execute   batches on an embedded LocalCluster or an existing Dask scheduler
    studies   named sweeps with their figures and reports
"""
