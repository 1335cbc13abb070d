"""The order in which pytest-xdist hands out the test files (``make test``: ``--dist loadfile
--no-loadscope-reorder``, one file per process at a time).

The files that take longest go first, so that the two processes end together instead of one
running a long file alone at the end; the first two are the ones that sweep the tiny run sets of
``tests/study/conftest.py``, so that each process sweeps one of them while the other is busy.
Everything else keeps the order of collection.
"""

import os

#: Longest first (seconds of one process, measured on the 2-core VM under load: 125, 45, 55, 5 with
#: both tiny sets swept elsewhere, ...).
FIRST = (
    "tests/study/test_sweep_executors.py",  # sweeps the tiny thesis set
    "tests/study/test_studies.py",  # sweeps the tiny dynamic set
    "tests/study/test_notebooks.py",
    "tests/study/test_browser.py",
    "tests/study/test_configuration_notebook.py",
    "tests/slam/test_kernel.py",
    "tests/slam/test_association.py",
    "tests/test_benchmarks.py",
    "tests/slam/test_properties.py",
    "tests/experiment/test_experiment.py",
    "tests/study/test_sweep.py",
    "tests/study/test_pages.py",
    "tests/experiment/test_real.py",
    "tests/model/test_environments.py",
)


def pytest_collection_modifyitems(config, items):
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return  # in one process the order changes nothing
    rank = {path: i for i, path in enumerate(FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::")[0], len(FIRST)))  # stable: the rest as collected
