"""The models of the world: angles, maps, the vehicle, the sensor, the study environments, changing
worlds (scenarios) and the real data sets (:mod:`fastslam_lite.model.datasets`).  The lowest layer:
it imports nothing of the package but ``files`` and ``errors``."""
