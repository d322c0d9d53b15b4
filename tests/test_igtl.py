"""The closed loop streamed over OpenIGTLink, received by a real pyigtl client on localhost."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np
import pyigtl  # a test dependency: pip install '.[test]'
import pytest
from shared_models import coarse_short_scenario, shared_model

from needlesteer.cli import main
from needlesteer.closed_loop import run_closed_loop
from needlesteer.closed_loop.igtl import IgtlStream, plan_points
from needlesteer.kinematics import positions_at_depths


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


_POLLS = 3000  # a pause of 20 ms each: a minute at least, and no clock read


def _until(client: object, received: list, done: object) -> None:
    """Append the client's messages to ``received`` until ``done(received)`` (the server
    sends from its own thread: wait for it, however slow the machine)."""
    for _ in range(_POLLS):
        if done(received):  # type: ignore[operator]
            return
        received += client.get_latest_messages()  # type: ignore[attr-defined]
        time.sleep(0.02)


def test_a_plan_s_points_are_its_kinematics_every_mm() -> None:
    T = np.eye(4)
    p = plan_points(T, np.array([0.0, 1.0]), np.array([2.0, 1.5]), 0.01)
    np.testing.assert_allclose(
        p, positions_at_depths(T, [0.0, 1.0], [2.0, 1.5], 0.01, [0, 1, 2, 3, 3.5]), atol=0
    )


def test_a_client_receives_the_tip_the_target_and_every_plan() -> None:
    s = coarse_short_scenario()
    model = shared_model(s)
    port = _free_port()
    stream = IgtlStream(port)
    client = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=port)
    try:
        for _ in range(_POLLS):
            if stream.server.is_connected():
                break
            time.sleep(0.02)
        assert stream.server.is_connected()
        frames: list = []
        received: list = []  # the client keeps the latest message of each device: poll

        def on_frame(loop: object) -> None:
            stream.frame(loop)  # type: ignore[arg-type]
            frames.append(loop)
            received.extend(client.get_latest_messages())

        run = run_closed_loop(
            s, s, model=model, world_model=model, rng=np.random.default_rng(0), on_frame=on_frame
        )
        loop = frames[-1]
        final_tip = loop.needle.pose(loop.estimates[-1].base_mm)

        def arrived(got: list) -> bool:
            plans = [m for m in got if m.device_name == "NeedlePlan"]
            tips = [m for m in got if m.device_name == "NeedleTip"]
            return len(plans) == 1 + len(run.replans) and any(
                np.allclose(m.matrix, final_tip, atol=1e-4) for m in tips[-1:]
            )

        _until(client, received, arrived)
    finally:
        client.stop()
        stream.close()
    assert arrived(received)  # every plan, and the last tip: the needle fit's last pose
    plans = [m for m in received if m.device_name == "NeedlePlan"]
    targets = [m for m in received if m.device_name == "TargetEstimate"]
    assert targets and all(np.allclose(m.matrix[:3, :3], np.eye(3)) for m in targets)
    # the last plan: from the last re-plan's estimated tip, a point a mm (float32)
    r = run.replans[-1]
    last = np.array(plans[-1].positions)
    np.testing.assert_allclose(last[0], r.tip_estimate_mm, atol=1e-4)
    assert len(last) == int(np.ceil(r.planned_arcs_mm.sum())) + 1
    steps = np.linalg.norm(np.diff(last, axis=0), axis=1)
    np.testing.assert_allclose(steps[:-1], 1.0, atol=1e-3)  # chords of 1 mm arcs
    # the first: the open-loop plan from the entry
    first = np.array(plans[0].positions)
    np.testing.assert_allclose(first[0], s.entry.start_mm, atol=1e-4)


def test_a_port_in_use_is_a_clear_error(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        rc = main(["closed-loop", "--igtl-port", str(port), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("needlesteer: error: --igtl-port") and "cannot serve" in err[0]
    assert main(["closed-loop", "--igtl-port", "80"]) == 2
    assert "--igtl-port must be 1024..65535" in capsys.readouterr().err
    argv = ["closed-loop", "--igtl-port", "20000", "--observations", "paper-3rotation"]
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    assert "--igtl-port streams a simulated run" in capsys.readouterr().err
