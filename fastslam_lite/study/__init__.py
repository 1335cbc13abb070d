"""Studies as data and the machinery that runs them: what a study is (:mod:`~fastslam_lite.study.spec`),
the studies (:mod:`~fastslam_lite.study.thesis`, :mod:`~fastslam_lite.study.dynamic`, the registry
:mod:`~fastslam_lite.study.studies`), run sets, the sweep and its executors, notebooks and pages."""
