"""One configuration of a study: the declared parameters (:mod:`~fastslam_lite.experiment.config`,
:mod:`~fastslam_lite.experiment.parameters`), the random draws (:mod:`~fastslam_lite.experiment.draws`),
the runs for context (:mod:`~fastslam_lite.experiment.baselines`), the run and its tidy table
(:mod:`~fastslam_lite.experiment.run`) and the run file (:mod:`~fastslam_lite.experiment.records`)."""
