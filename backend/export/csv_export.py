"""CSV exports (plain comma-separated text, a header row, SI units; readable by any tool).

- ``frames``: one row per skeleton frame of one actor: ``t`` (s from the first frame), ``t_gateway``
  (s, the actor's gateway clock, as in the samples table and its live poses), the root position
  (m, world ENU), per segment ``q_world_segment`` (``<segment>.qw,qx,qy,qz``), per segment its
  proximal joint position (``<segment>.joint_x_m`` .. ``z``, m, world ENU), per joint its three
  angles in rad (``<joint>.<angle>_rad``, ``docs/joint_angles.md``), and, when the session has
  markers, ``marker``: the label of each marker on the frame nearest its ``t_s`` (s from the
  recording's start, taken as the first exported frame), else empty.
  With the take's wall clock (:mod:`backend.export.timecode`), before ``marker``: ``t_unix_s``
  (the frame's wall-clock time, s since 1970 UTC, ms) and ``timecode`` (its time-of-day timecode,
  ``HH:MM:SS:FF`` at the take's rate, local time, non-drop).
  Its frames are the BVH's at the take's rate (:func:`backend.export.bvh_rig.frame_times`);
  ``t`` counts from the first of them;
- ``samples``: one row per node sample as received, scaled to SI: ``t`` (s, gateway clock),
  gateway, node, segment, counter, ``gyr_x..z`` rad/s, ``acc_x..z`` m/s^2, ``mag_x..z`` uT, mag_fresh.
"""

from __future__ import annotations

import io

import numpy as np

from backend.export.bvh_rig import frame_times
from backend.export.text_rows import BLOCK_ROWS, RowFormat, fixed_tails, write_rows, write_text
from backend.export.timecode import TakeClock
from backend.sessions.processing import Processed

__all__ = ["frames_csv", "samples_csv", "write_frames_csv", "write_samples_csv", "marker_labels", "TABLES"]

TABLES = ("frames", "samples")


def marker_labels(markers, t_frames: np.ndarray) -> list[str]:
    """Per frame (times ``t_frames``, s from the recording's start), the label of every marker
    (``{"t_s", "label"}``) whose nearest frame it is, joined with ``" | "``; empty elsewhere.
    A marker with an empty label is written ``marker``; commas and quotes become spaces."""
    out = [""] * len(t_frames)
    for m in markers or []:
        try:
            t = float(m["t_s"])
        except (KeyError, TypeError, ValueError):
            continue
        if not np.isfinite(t) or not len(t_frames):
            continue
        k = int(np.argmin(np.abs(t_frames - t)))
        label = " ".join(str(m.get("label") or "marker").replace(",", " ").replace('"', " ").split())
        out[k] = f"{out[k]} | {label}" if out[k] else label
    return out


def frames_csv(
    p: Processed, markers=(), *, duration_s: float | None = None, clock: TakeClock | None = None
) -> str:
    """The frames table (module docstring); ``markers``: the session's, ``duration_s``: its
    duration, ``clock``: the wall clock of the processed frames (time 0: ``p.t`` = 0), if known."""
    out = io.StringIO()
    write_frames_csv(out, p, markers, duration_s=duration_s, clock=clock)
    return out.getvalue()


def write_frames_csv(
    out, p: Processed, markers=(), *, duration_s: float | None = None, clock: TakeClock | None = None
) -> None:
    """:func:`frames_csv` written to the text or binary stream ``out`` (UTF-8) a block of rows
    at a time; a take processed without joints has its segments, joints and angles made a block at a time
    (every value is a frame's own, so the same bits as for the whole take). ``clock``: the
    take's wall clock, written as ``t_unix_s`` and ``timecode`` after the numbers."""
    t = frame_times(len(p.t), p.rate_hz, duration_s, None)
    k = np.clip(np.rint(t * p.rate_hz).astype(int), 0, len(p.t) - 1)
    t_rel = p.t[k] - p.t[k[0]]
    joint_names = list(p.angles) if p.p_world_joint is not None else list(p.angle_names)
    head = ["t", "t_gateway", "root_x_m", "root_y_m", "root_z_m"]
    for s in p.segments:
        head += [f"{s}.qw", f"{s}.qx", f"{s}.qy", f"{s}.qz"]
    for s in p.segments:
        head += [f"{s}.joint_x_m", f"{s}.joint_y_m", f"{s}.joint_z_m"]
    for j in joint_names:
        head += [f"{j}.{n}_rad" for n in p.angle_names[j]]
    fields = ["%.6f"] * len(head) + (["%.3f"] if clock is not None else [])  # t_unix_s: ms
    fmt = RowFormat(",".join(fields))
    labels = marker_labels(markers, t_rel) if markers else None
    tail = (["t_unix_s", "timecode"] if clock is not None else []) + (["marker"] if markers else [])
    write_text(out, ",".join(head + tail) + "\n")
    for a in range(0, len(k), BLOCK_ROWS):
        kb = k[a : a + BLOCK_ROWS]
        q = p.q_world_segment_rows(int(kb[0]), int(kb[-1]) + 1)
        if len(q) != len(kb) or np.any(np.diff(kb) != 1):  # frames repeated (a take shorter than its grid)
            q = q[kb - kb[0]]
        if p.p_world_joint is not None:
            joints, angles = p.p_world_joint[kb], {j: p.angles[j][kb] for j in joint_names}
        else:
            joints, angles = p.pose_rows(q, p.p_world_root[kb])
        cols = [t_rel[a : a + len(kb), None], (p.t[kb] + p.t0)[:, None], p.p_world_root[kb]]
        cols += [q.reshape(len(kb), -1), joints.reshape(len(kb), -1)] + [angles[j] for j in joint_names]
        if clock is not None:
            cols.append((clock.start_unix_s + p.t[kb])[:, None])
        data = np.concatenate(cols, axis=1)
        del cols, q, joints, angles
        tails = None  # the text columns after the numbers, per row of this block
        if clock is not None and labels is not None:
            tails = [f",{c},{m}" for c, m in zip(clock.timecodes(p.t[kb]), labels[a : a + len(kb)])]
        elif clock is not None and clock.fps <= 100:  # ",HH:MM:SS:FF" made by numpy
            text = np.empty((len(kb), 12), np.uint8)
            text[:, 0] = ord(",")
            text[:, 1:] = clock.timecode_text(p.t[kb])
            tails = fixed_tails(text)
        elif clock is not None:
            tails = [f",{c}" for c in clock.timecodes(p.t[kb])]
        elif labels is not None:
            tails = [f",{m}" for m in labels[a : a + len(kb)]]
        write_rows(out, data, fmt, tails=tails)


def samples_csv(p: Processed) -> str:
    out = io.StringIO()
    write_samples_csv(out, p)
    return out.getvalue()


def write_samples_csv(out, p: Processed) -> None:
    """:func:`samples_csv` written to the text or binary stream ``out`` a block of rows at a time."""
    write_text(
        out,
        "t,gateway,node,segment,counter,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z,mag_fresh\n",
    )
    for ns in p.nodes:
        seg = (ns.segment or "").replace("%", "")
        fmt = (
            f"%.6f,{ns.gateway_id},{ns.node},{seg},%d,"
            + ",".join(["%.6f"] * 3 + ["%.5f"] * 3 + ["%.3f"] * 3)
            + ",%d"
        )
        data = np.column_stack([ns.t, ns.counter, ns.gyr, ns.acc, ns.mag, ns.mag_valid.astype(int)])
        write_rows(out, data, RowFormat(fmt))
