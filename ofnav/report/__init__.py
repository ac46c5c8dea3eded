"""What a lockstep flight is judged by, from its :class:`ofnav.recorder.FlightRecord` and scenario.

- :mod:`ofnav.report.metrics`: the metrics as dataclasses (:class:`~ofnav.report.metrics.FlightMetrics`)
  and their metrics.json form;
- :mod:`ofnav.report.measure`: computing them (:func:`~ofnav.report.measure.compute_metrics`);
- :mod:`ofnav.report.plots`: the PNG plots;
- :mod:`ofnav.report.flow_errors`: the ground's optic flow against the true flow (both use it);
- :mod:`ofnav.report.json_form`: dataclasses to JSON values, by metrics.json's rules.
"""
