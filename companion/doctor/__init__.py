"""`companion doctor CONFIG`: a read-only preflight of the link, the autopilot's
parameters, the camera, the calibration, the target, the clocks and the board.

- :mod:`companion.doctor.facts`: what was measured (frozen dataclasses, no judgement);
- :mod:`companion.doctor.probe`: the edge that measures it, with the daemon's own link,
  camera reader, frame processor and hover estimate; it never arms, never changes the
  mode and never sets a parameter;
- :mod:`companion.doctor.checks`, :mod:`companion.doctor.checks_camera`: the judgement
  (pure): facts -> PASS / WARN / FAIL rows;
- :mod:`companion.doctor.report`: the table, the JSON file and the exit code.
"""
