"""FastSLAM: the state (:mod:`~fastslam_lite.slam.state`), the compiled kernel
(:mod:`~fastslam_lite.slam.kernel`), the batched filter (:mod:`~fastslam_lite.slam.filter`), the
negative-information policies (:mod:`~fastslam_lite.slam.policies`), the evaluation of its maps and
poses (:mod:`~fastslam_lite.slam.evaluation`) and the numpy test oracle (:mod:`~fastslam_lite.slam.oracle`)."""
