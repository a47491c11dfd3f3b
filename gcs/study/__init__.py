"""`gcs study`: learning campaigns on the in-process simulated vehicle, faster than real time.

Modules, each depending only on those listed before it:

- `spec`: the configuration checked and expanded into runs of plain data (`RunSpec`,
  `RunResult`, `plan_runs`, `StudyError`).
- `inputs`: the files a run needs, read on the client (model, trajectory CSV, correction
  library), and the library written back.
- `study`: one run flown (`fly_run`), its summary and its session records.
- `executors`: where runs are flown (this machine or a Dask cluster).
- `output`: what is written on disk (sessions, failure reports, the comparison of a sweep).
- `sweep`: the client's loop over the runs (progress, sessions written, failures, resume).
- `command`: the command line (`add_study_parser`, `run_study`).
"""
