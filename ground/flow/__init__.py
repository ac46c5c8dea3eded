"""The paper's prediction-based optic flow with adaptive patch (Kendoul et al. 2009, section 3, Fig. 3).

One module per stage, each citing its equations:

- :mod:`~ground.flow.prediction`: search-centre prediction, eq. 1 with eq. 14, and its fallbacks;
- :mod:`~ground.flow.block_matching`: nominal displacement by SAD block matching, eqs. 2-3, with the
  progressive enlargement of the search area;
- :mod:`~ground.flow.adaptive_patch`: the patch deformed by the rotational flow, eqs. 4-5;
- :mod:`~ground.flow.lucas_kanade`: sub-pixel refinement, eqs. 6-11;
- :mod:`~ground.flow.vector_kf`: the per-vector Kalman filter, eq. 12, with outlier gating;
- :mod:`~ground.flow.quality`: the quality figure and validity of each vector;
- :mod:`~ground.flow.measurement`: the measurement on any two images, :func:`measure`;
- :mod:`~ground.flow.pipeline`: the stateful filter, :class:`PredictiveFlow`, and the
  :class:`FlowField` it returns.

It is sent as OFNAV_FLOW_FIELD, :class:`protocol.mavlink.messages.FlowFieldMessage` (where what the
message means is documented); the vehicle's prediction comes in as OFNAV_FLOW_PREDICTION,
:class:`protocol.mavlink.messages.FlowPredictionMessage`.

Positions are centred image coordinates (x right, y down, origin at the image centre) in the newer
frame; displacements go from the older frame to the newer; flow is displacement over the interval.
"""

from ground.flow.measurement import Measurement, MeasureParams, measure
from ground.flow.pipeline import FlowField, FlowParams, PredictiveFlow
from ground.flow.prediction import PredictionParams

__all__ = [
    "FlowField",
    "FlowParams",
    "MeasureParams",
    "Measurement",
    "PredictionParams",
    "PredictiveFlow",
    "measure",
]
