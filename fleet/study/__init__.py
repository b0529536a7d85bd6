"""Studies: a base config varied over a grid or random draws, replicated over seeds, each run a Parquet row.

- :mod:`fleet.study.spec` -- the study file (``[study]``), validated.
- :mod:`fleet.study.paths` -- dotted paths into a config (``faults.0.delay_ms``).
- :mod:`fleet.study.points` -- the points and runs, each resolved into a config and validated.
- :mod:`fleet.study.execute` -- one run, where a runner puts it: its config in, its row out.
- :mod:`fleet.study.rows` -- a run's figures as the results' columns.
- :mod:`fleet.study.runners` -- the runner interface and the serial runner.
- :mod:`fleet.study.dask_runner` -- the runs on Dask distributed (the only module that imports it).
- :mod:`fleet.study.results` -- the rows streamed to Parquet, resumable.
- :mod:`fleet.study.conduct` -- a study through a runner into its results.
- :mod:`fleet.study.summary`, :mod:`fleet.study.figure` -- the median and band over seeds, as a table and a figure.
"""

from __future__ import annotations

from fleet.study.conduct import Tally, run_study, study_schema, study_tasks
from fleet.study.points import Run, Study, StudyShape, open_study
from fleet.study.results import ResultsError, ResultsWriter, finished, read_results
from fleet.study.spec import StudyError, StudySpec, load_study, parse_study

__all__ = ["ResultsError", "ResultsWriter", "Run", "Study", "StudyError", "StudyShape", "StudySpec", "Tally", "finished", "load_study",
           "open_study", "parse_study", "read_results", "run_study", "study_schema", "study_tasks"]
