"""fastslam_lite: a fast, vectorised FastSLAM 1.0 and a study of negative landmark information."""

__version__ = "0.1.0"
