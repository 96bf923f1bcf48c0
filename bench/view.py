"""Benchmark of the lab view: start-up and the arm update rate, against viser's own URDF path.

Run: ``./run bench view``. Prints ``import viser`` time, time until the page answers HTTP,
time to parse and send the iCub's visual meshes (:class:`tpc_hw.view.robot.RobotScene`), and
arm updates per second through it vs viser's ``ViserUrdf.update_cfg`` when ``yourdfpy`` is
installed (the baseline, measured in the same run; skipped with a note if it is not).

Timing only; nothing here asserts. No browser is connected (the server-side cost only).
"""

from __future__ import annotations

import argparse
import time
import urllib.request

import numpy as np


def _rate(fn, seconds: float) -> float:
    n = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn(n)
        n += 1
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="per update-rate figure")
    args = ap.parse_args()
    t0 = time.perf_counter()
    import viser  # noqa: F401

    t1 = time.perf_counter()
    from tpc_hw.view.app import LabView
    from tpc_hw.view.robot import RobotScene

    view = LabView(robot=False)
    for _ in range(200):
        try:
            urllib.request.urlopen(view.url, timeout=1).read()
            break
        except OSError:
            time.sleep(0.05)
    t2 = time.perf_counter()
    robot = RobotScene(view.server.scene, root="/bench")
    t3 = time.perf_counter()

    def ours(n: int) -> None:
        robot.set_arm("right", np.full(7, 0.01 * (n % 50)))
        robot.push()

    r_ours = _rate(ours, args.seconds)
    print(f"import viser            {t1 - t0:8.2f} s")
    print(f"page answers HTTP after {t2 - t1:8.2f} s")
    print(f"iCub meshes sent        {t3 - t2:8.2f} s  ({len(robot.parts)} meshes, "
          f"{sum(p.moves for p in robot.parts)} on the arms, {robot.n_faces} triangles)")
    print(f"arm updates (RobotScene) {r_ours:7.0f} /s")
    try:
        import icub_models
        import yourdfpy
        from viser.extras import ViserUrdf
    except ImportError:
        print("baseline ViserUrdf.update_cfg: yourdfpy not installed (pip install yourdfpy)")
    else:
        from pathlib import Path

        urdf = Path(icub_models.get_model_file("iCubGazeboV2_5"))
        share = urdf.parent.parent.parent

        def handler(name: str) -> str:
            prefix = "package://iCub/"
            return str(share / name[len(prefix):]) if name.startswith(prefix) else name

        u = yourdfpy.URDF.load(str(urdf), filename_handler=handler)
        vu = ViserUrdf(view.server, u, root_node_name="/baseline")
        nj = len(vu.get_actuated_joint_names())
        r_base = _rate(lambda n: vu.update_cfg(np.full(nj, 0.01 * (n % 50))), args.seconds)
        print(f"arm updates (ViserUrdf)  {r_base:7.0f} /s   ratio {r_ours / r_base:.1f}x")
    view.close()


if __name__ == "__main__":
    main()
