"""What a vehicle knows of itself and the world: its state estimator, its sonar memory, the front end
that feeds them from the sensor bundles.

Importing this package installs the lean filterpy (:mod:`vehicle.navigation.lean_filterpy`) before
the estimator imports filterpy.
"""

from vehicle.navigation.lean_filterpy import lean_filterpy

lean_filterpy()
