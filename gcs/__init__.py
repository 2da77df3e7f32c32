"""``gcs``: a MAVLink ground station (``shoal-gcs``) for Shoal's fleet and any standard MAVLink vehicle.

It depends on pymavlink, rich and the standard library only -- never on Shoal's vehicle, simulator,
lab or fleet code -- so what it does against a Shoal vehicle it does against any other. The
MAVLink vocabulary it shares with the vehicle (the mission item and its conversions, the mode
numbers, the signing key, the parameter encoding) is :mod:`common.mavlink`, which imports pymavlink
only. Modules:

- :mod:`gcs.connection`: :class:`~gcs.connection.GroundStation`, the connections, discovery and
  telemetry; :mod:`gcs.vehicle_info` (what is known of a vehicle); :mod:`gcs.errors`.
- :mod:`gcs.vehicle`: :class:`~gcs.vehicle.VehicleHandle`, one vehicle's protocols over a
  :mod:`gcs.channel`: :mod:`gcs.command_protocol`, :mod:`gcs.mission_protocol`,
  :mod:`gcs.param_protocol`, all retrying through :func:`gcs.retry.exchange`.
- Files and names: :mod:`gcs.mission_files` (.plan, QGC WPL 110, CSV), :mod:`gcs.param_files`
  (MAVProxy's format), :mod:`gcs.fleet_file` (``fleet.json``), :mod:`gcs.modes` (mode names and
  the spelling a vehicle uses).
- :mod:`gcs.status` (the status table), :mod:`gcs.statustext`, :mod:`gcs.bench`, :mod:`gcs.cli`
  (the command line).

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
