"""CSV exports (plain comma-separated text, a header row, SI units; readable by any tool).

- ``frames``: one row per skeleton frame of one actor: ``t`` (s from the first frame), ``t_gateway``
  (s, the actor's gateway clock, as in the samples table and its live poses), the root position
  (m, world ENU), per segment ``q_world_segment`` (``<segment>.qw,qx,qy,qz``), per segment its
  proximal joint position (``<segment>.joint_x_m`` .. ``z``, m, world ENU), per joint its three
  angles in rad (``<joint>.<angle>_rad``, ``docs/joint_angles.md``);
- ``samples``: one row per node sample as received, scaled to SI: ``t`` (s, gateway clock),
  gateway, node, segment, counter, ``gyr_x..z`` rad/s, ``acc_x..z`` m/s^2, ``mag_x..z`` uT, mag_fresh.
"""

from __future__ import annotations

import io

import numpy as np

from backend.sessions.processing import Processed

__all__ = ["frames_csv", "samples_csv", "TABLES"]

TABLES = ("frames", "samples")


def frames_csv(p: Processed) -> str:
    head = ["t", "t_gateway", "root_x_m", "root_y_m", "root_z_m"]
    cols = [p.t[:, None], (p.t + p.t0)[:, None], p.p_world_root]
    for i, s in enumerate(p.segments):
        head += [f"{s}.qw", f"{s}.qx", f"{s}.qy", f"{s}.qz"]
        cols.append(p.q_world_segment[:, i])
    for i, s in enumerate(p.segments):
        head += [f"{s}.joint_x_m", f"{s}.joint_y_m", f"{s}.joint_z_m"]
        cols.append(p.p_world_joint[:, i])
    for j, a in p.angles.items():
        head += [f"{j}.{n}_rad" for n in p.angle_names[j]]
        cols.append(a)
    out = io.StringIO()
    out.write(",".join(head) + "\n")
    np.savetxt(out, np.concatenate(cols, axis=1), fmt="%.6f", delimiter=",")
    return out.getvalue()


def samples_csv(p: Processed) -> str:
    out = io.StringIO()
    out.write(
        "t,gateway,node,segment,counter,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z,mag_fresh\n"
    )
    for ns in p.nodes:
        seg = (ns.segment or "").replace("%", "")
        fmt = (
            f"%.6f,{ns.gateway_id},{ns.node},{seg},%d,"
            + ",".join(["%.6f"] * 3 + ["%.5f"] * 3 + ["%.3f"] * 3)
            + ",%d"
        )
        data = np.column_stack([ns.t, ns.counter, ns.gyr, ns.acc, ns.mag, ns.mag_valid.astype(int)])
        np.savetxt(out, data, fmt=fmt)
    return out.getvalue()
