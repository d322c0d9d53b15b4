"""The paper phantom planned with the tissue held still (the "traditional" planner).

Computes on import; ``visualize()`` draws the plan to ``paper_static_plan.png``. The test
suite imports this file and checks ``result`` against the reference numbers below.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from needlesteer.planning import plan_static
from needlesteer.scenario import load_scenario

scenario = load_scenario("paper-phantom")
result = plan_static(scenario)

# reference values of this plan (the model's own numbers, not a measurement)
REFERENCE = {"target_error_mm": 0.0, "clearance_O5_mm": 1.151, "n_segments": 3}


def visualize(path: Path = Path("paper_static_plan.png")) -> Path:
    """Draw the phantom, the candidate fan and the chosen path."""
    from needlesteer.plot import plan_figure

    plan_figure(scenario, result, path)
    return path


if __name__ == "__main__":
    print(
        f"status {result.status}; bevel {np.degrees(result.bevel_rad).round(2)} deg; "
        f"O5 clearance {result.clearance_mm['O5']:.3f} mm"
    )
    print(f"wrote {visualize()}")
