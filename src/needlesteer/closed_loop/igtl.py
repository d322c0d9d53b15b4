"""The closed loop streamed to 3D Slicer over OpenIGTLink.

With ``needlesteer closed-loop --igtl-port PORT`` the loop serves OpenIGTLink on
localhost:PORT through pyigtl. In Slicer's OpenIGTLinkIF module, add a client connection to
that port and the nodes below appear and move as the insertion goes on:

- ``NeedleTip`` (TRANSFORM): the controller's estimated tip frame, every frame it
  processes. It is a 4 x 4 matrix in mm whose columns are the needle's body axes and the
  tip (the needle's axis is the third column).
- ``TargetEstimate`` (TRANSFORM): the target where the controller estimates it, as a
  translation, once the tissue model's estimate exists.
- ``NeedlePlan`` (POINT): the path still to go, one point a mm from the estimated tip.
  It is sent at the start (the open-loop plan) and again at every re-plan.

Coordinates are the scenario's, in its ``frame`` (RAS for Slicer unless it says LPS).
OpenIGTLink's POINT carries 32-bit floats, so a point is accurate to about 1e-5 mm. The
messages are queued, and pyigtl sends them from its own thread, so a slow or absent client
never holds the loop back. A frame sent before a client connects is not kept for it.

Cost per frame: two small messages; per plan, one forward-kinematics sampling, O(L) for L mm
of path.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from needlesteer.kinematics import positions_at_depths
from needlesteer.se3 import FloatArray

if TYPE_CHECKING:
    from needlesteer.closed_loop.controller import ClosedLoop

__all__ = ["IgtlStream", "plan_points"]


def plan_points(
    T_tip: FloatArray, rotations_rad: FloatArray, arcs_mm: FloatArray, kappa: float
) -> FloatArray:
    """The path (N, 3) of a plan from the tip frame ``T_tip`` (4, 4): a point every mm of
    arc and at the end."""
    arcs = np.asarray(arcs_mm, dtype=np.float64)
    total = float(arcs.sum())
    depths = np.append(np.arange(0.0, total, 1.0), total)
    return positions_at_depths(T_tip, rotations_rad, arcs, kappa, depths)


class IgtlStream:
    """An OpenIGTLink server on localhost that streams a :class:`ClosedLoop` (see the
    module).

    Parameters
    ----------
    port : int
        The TCP port to serve on (localhost only).

    Raises
    ------
    ImportError
        pyigtl is not installed (``pip install 'needlesteer[igtl]'``).
    OSError
        The port cannot be served.
    """

    def __init__(self, port: int):
        import pyigtl

        self._igtl: Any = pyigtl
        self.server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
        self.port = port
        self._plans_sent = -1  # the number of re-plans whose path was sent; -1: none yet

    def frame(self, loop: ClosedLoop) -> None:
        """Send what the controller believes after its last frame, and its newest plan."""
        if self._plans_sent < len(loop.replans):
            self._send_plan(loop)
        if not loop.estimates:
            return
        est = loop.estimates[-1]
        tip = loop.needle.pose(est.base_mm)
        self._send(self._igtl.TransformMessage(tip, device_name="NeedleTip"))
        if est.target_mm is not None:
            at = np.eye(4)
            at[:3, 3] = est.target_mm
            self._send(self._igtl.TransformMessage(at, device_name="TargetEstimate"))

    def close(self) -> None:
        """Stop serving."""
        self.server.stop()

    def _send_plan(self, loop: ClosedLoop) -> None:
        kappa = loop.s.needle.curvature_per_mm
        if loop.replans:
            r = loop.replans[-1]
            T = loop.needle.pose(r.base_mm)  # its heading; the start is the re-plan's own
            T[:3, 3] = r.tip_estimate_mm
            points = plan_points(T, r.planned_rotations_rad, r.planned_arcs_mm, kappa)
        else:
            plan = loop.plan
            T0 = loop.s.entry.pose()
            points = plan_points(T0, plan.rotations_rad, plan.lengths_mm, kappa)
        names = [f"plan-{i + 1}" for i in range(len(points))]
        if self._send(self._igtl.PointMessage(points, names=names, device_name="NeedlePlan")):
            self._plans_sent = len(loop.replans)  # (else sent again when a client is there)

    def _send(self, message: Any) -> bool:
        """Queue ``message`` if a client is connected; whether it was."""
        if not self.server.is_connected():
            return False
        self.server.send_message(message, wait=False)  # queued: the loop never waits on it
        return True
