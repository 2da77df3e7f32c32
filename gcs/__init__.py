"""``gcs``: a MAVLink ground station (``shoal-gcs``) for Shoal's fleet and any standard MAVLink vehicle.

It depends on pymavlink, rich and the standard library only -- never on Shoal's vehicle, simulator,
lab or fleet code -- so what it does against a Shoal vehicle it does against any other. Modules:
:mod:`gcs.client` (:class:`~gcs.client.GroundStation`, the protocols), :mod:`gcs.mission_files`
(.plan, QGC WPL 110, CSV), :mod:`gcs.param_files` (MAVProxy's format), :mod:`gcs.modes`
(ArduSub and PX4 mode numbers), :mod:`gcs.status` (the status table), :mod:`gcs.fleet_file`
(``fleet.json``), :mod:`gcs.signing` (passphrase to key), :mod:`gcs.cli` (the command line).

pymavlink's ``mavutil`` speaks MAVLink 1 unless ``MAVLINK20`` is set before it is first imported;
importing ``gcs`` sets it (and switches a ``mavutil`` imported earlier to MAVLink 2).
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("MAVLINK20", "1")
if "pymavlink.mavutil" in sys.modules:  # imported before us, perhaps as MAVLink 1
    _mavutil = sys.modules["pymavlink.mavutil"]
    if getattr(_mavutil.mavlink, "WIRE_PROTOCOL_VERSION", "2.0") != "2.0":
        _mavutil.set_dialect(_mavutil.current_dialect)
