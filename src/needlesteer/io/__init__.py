"""The file formats needlesteer reads and writes, one module a format.

- :mod:`~needlesteer.json_values`: numbers as the files hold them (rounded to 1e-6,
  ``null`` for infinity and NaN); a leaf that imports only numpy, shared by every format.
- :mod:`~needlesteer.io.plan_file`: ``plan.json``, written by ``plan`` and read back, as a
  contract, by ``simulate --plan``.
- :mod:`~needlesteer.io.simulation_file`: ``markers.csv``, ``simulation.json``,
  ``field.vtu``.
- :mod:`~needlesteer.io.calibration_file`: ``calibration.json``.
- :mod:`~needlesteer.io.closed_loop_file`: ``trajectory.csv``, ``estimates.csv``,
  ``closed_loop.json``.

Every file is written atomically through :mod:`needlesteer.output` (a leaf of the lowest
layer, used by the tissue cache and the figures too, so it stays outside this package).
This package's ``__init__`` imports nothing: importing one format does not load the others.
"""
