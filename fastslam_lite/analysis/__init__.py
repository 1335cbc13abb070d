"""From run tables to findings: metrics per run (:mod:`~fastslam_lite.analysis.metrics`), paired and
cluster-aware inference (:mod:`~fastslam_lite.analysis.inference`), when a method first differs
(:mod:`~fastslam_lite.analysis.divergence`), tables (:mod:`~fastslam_lite.analysis.tables`), figures
(:mod:`~fastslam_lite.analysis.plots`), reading a run set (:mod:`~fastslam_lite.analysis.runfiles`) and
TUM export (:mod:`~fastslam_lite.analysis.export`)."""
