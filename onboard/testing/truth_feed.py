"""TEST ONLY: the simulator's truth as the real-time flight software's translation estimator.

Until the vision estimator exists, the real processes can fly only on
:class:`onboard.testing.truth_estimator.TruthEstimator`. This module is the one place where the onboard
process gets it: over a link of its own, the truth feed the simulator offers when (and only when) the
configuration says ``onboard.test_truth_estimator = true``. Remove this module, the switch and the
truth-feed link when the vision estimator lands.
"""

from __future__ import annotations

from onboard.testing.truth_estimator import TruthEstimator
from protocol.runtime.process import ProcessError, RealtimeProcess

NOTICE = "TEST ONLY: flying on simulator truth (onboard.test_truth_estimator), not on vision"


def open_truth_feed(process: RealtimeProcess) -> TruthEstimator:
    """Connect to the simulator's truth feed and return the estimator it feeds.

    Raises:
        ProcessError: the configuration does not ask for it (it is refused unless it does).
    """
    config = process.config
    if not config.onboard.test_truth_estimator:
        raise ProcessError(
            "the truth estimator flies on the simulator's truth and is refused unless "
            "onboard.test_truth_estimator = true (a test setting)"
        )
    bus = process.open_link("truth_feed", connect=[config.links.truth_feed.connect])
    estimator = TruthEstimator()
    bus.subscribe(process.topics.truth, estimator.on_truth_payload)
    return estimator
