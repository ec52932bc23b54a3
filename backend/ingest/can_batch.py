"""The CAN frames of a raw file (:mod:`backend.ingest.raw_file`, records of kind RAW_CAN and
RAW_CAN_FD) decoded at once: the samples a replay through :meth:`backend.ingest.hub.Ingest.feed_can`
delivers, exactly, at the speed of numpy.

The per-frame path stays the reference; this is the same rules on arrays:

- every frame is checked as :func:`~backend.protocol.can_codec.decode_frame` checks it (the
  id, the kind, the length, the reserved bytes and status bits) in numpy, and a bad one is
  counted by reason and dropped, as the ingest does (it never touches a gateway's state);
- a CONFIG frame is decoded by ``decode_frame`` itself (one call per distinct payload) and taken
  by the ingest's own :class:`~backend.ingest.gateways.GatewayState` in file order (the node cap,
  a rate change restarting the node's timeline); a node's config sent again unchanged is
  skipped, since it changes nothing;
- each bus (the record's channel, the ingest's gateway id) gets its gateway in the order its
  first good frame came; beyond ``max_gateways`` its frames are counted ``too_many_gateways``;
- one numba kernel a bus walks its sample frames in file order: the classic assembler
  (:class:`~backend.protocol.can_codec.ClassicAssembler`: acc, gyr and mag joined by node and
  counter, an unfinished sample dropped and counted ``incomplete``), the samples of nodes with no
  config yet dropped and counted (``no_config``), and the timeline of
  :meth:`~backend.ingest.timing.NodeTimelines.process` of one sample anchored on its frame's
  receive time (counter unwrapping, gaps counted lost, duplicates, late samples, node resets,
  the clock offset's minimum filter, clock jumps), sample by sample as the ingest does it.

STATUS and SYNC frames deliver no samples (the ingest keeps the last status report only); they
count for the order the buses first came in. Nothing falls back to the reference: a bad frame, a
late config, a reset node or a receive-clock jump are all the kernel's cases; the batch reader
replays with no gateway expiry (as offline processing does).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from backend.ingest.gateways import GatewayState
from backend.ingest.timeline_kernel import anchor_node, forget_node, node_scales
from backend.protocol.can_codec import FD_SAMPLE_BYTES, Kind, decode_frame
from backend.protocol.layout import STATUS_KNOWN_BITS, DecodeError, Reason, Status

__all__ = ["CanBatch", "read_can"]

# the kernel's frame operations
_OP_CLASSIC, _OP_FD, _OP_CONFIG = 0, 1, 2
_MAG_VALID = int(Status.MAG_VALID)
_RESET = int(Status.RESET)
#: payload bytes of each 5-bit frame kind (0: no such kind)
_LENGTH = np.zeros(32, np.int64)
for _k in (Kind.SYNC, Kind.ACC, Kind.GYR, Kind.MAG, Kind.STATUS, Kind.CONFIG):
    _LENGTH[int(_k)] = 8
_LENGTH[int(Kind.FD_SAMPLE)] = FD_SAMPLE_BYTES
#: the kinds' place in the counts (gyr, acc, mag), -1 for the others
_AXIS = np.full(32, -1, np.int64)
_AXIS[int(Kind.GYR)], _AXIS[int(Kind.ACC)], _AXIS[int(Kind.MAG)] = 0, 1, 2


@dataclass
class CanBatch:
    """What a replay of a raw file's CAN frames delivers. ``columns``: per ``(gateway, node)``
    the arrays of :class:`backend.ingest.raw_batch.RawBatch`; ``configs``: the node configs known
    at the end; ``clock_jumps``, ``bad_by_reason``: the ingest's counters; ``events``: its
    per-sample counters, ``incomplete``, ``lost``, ``duplicates``, ``late``, ``resyncs`` (totals)
    and ``no_config`` (``{(gateway, node): samples dropped}``)."""

    columns: dict
    configs: dict
    clock_jumps: int
    bad_by_reason: dict
    events: dict


def _bad_reasons(buf: np.ndarray, hdr: np.ndarray, pay: np.ndarray) -> np.ndarray:
    """Per frame, the index into ``_REASONS`` of why ``decode_frame`` refuses it (0: it does not,
    or only a CONFIG frame's content can still fail: :func:`_configs` decides those)."""
    can_id = hdr["can_id"].astype(np.int64)
    length = hdr["length"].astype(np.int64)
    kind = np.minimum(can_id >> 6, 31)
    out = np.zeros(len(hdr), np.int8)
    frame = can_id > 0x7FF
    out[frame] = 1
    typ = ~frame & (_LENGTH[kind] == 0)
    out[typ] = 2
    ln = ~frame & ~typ & (length != _LENGTH[kind])
    out[ln] = 3
    ok = out == 0
    st = np.flatnonzero(ok & (kind == int(Kind.STATUS)))
    out[st[buf[pay[st] + 5] != 0]] = 4
    fd = np.flatnonzero(ok & (kind == int(Kind.FD_SAMPLE)))
    p = pay[fd]
    flags = (buf[p + 3] != 0) | (buf[p + 22] != 0) | (buf[p + 23] != 0)
    flags |= (buf[p + 2] & (0xFF & ~STATUS_KNOWN_BITS)) != 0
    out[fd[flags]] = 4
    return out


_REASONS = (None, Reason.BAD_FRAME, Reason.BAD_TYPE, Reason.BAD_LENGTH, Reason.BAD_FLAGS)


def _count(bad: dict, reason: str, n: int) -> None:
    if n:
        bad[reason] = bad.get(reason, 0) + int(n)


def _configs(data: bytes, hdr: np.ndarray, pay: np.ndarray, at: np.ndarray, bad: dict) -> dict:
    """The :class:`~backend.protocol.layout.NodeConfig` of each CONFIG frame ``at`` (indices into
    ``hdr``) that decodes, by index; the others counted in ``bad``. One decode a distinct frame."""
    out, seen = {}, {}
    for i in at.tolist():
        a = int(pay[i])
        key = (int(hdr["can_id"][i]), data[a : a + 8])
        hit = seen.get(key)
        if hit is None:
            try:
                hit = decode_frame(key[0], key[1]).value
            except DecodeError as exc:
                hit = exc.reason.value
            except Exception:  # noqa: BLE001 - as the ingest: a decoder bug drops the frame
                hit = Reason.DECODER_ERROR.value
            seen[key] = hit
        if isinstance(hit, str):
            _count(bad, hit, 1)
        else:
            out[i] = hit
    return out


@numba.njit(cache=True)
def _i16(buf, p):  # pragma: no cover - compiled
    v = np.int64(buf[p]) | (np.int64(buf[p + 1]) << 8)
    return v - 65536 if v >= 32768 else v


@numba.njit(cache=True)
def _frames(buf, pay, op, node, arg, recv, cfg_rate, cfg_reset, tp):  # pragma: no cover - compiled
    """One bus's frames in file order through the assembler and the timelines.

    ``op``: per frame :data:`_OP_CLASSIC` (``arg``: its axis, 0 gyr 1 acc 2 mag), :data:`_OP_FD`
    or :data:`_OP_CONFIG` (``arg``: its row of ``cfg_rate`` and ``cfg_reset``: the node's rate
    and whether the config restarts its timeline); ``pay``: payload starts in ``buf``; ``tp``:
    max_gap_s, max_late_run, anchor_drift_ppm, clock_jump_s. Returns per delivered sample (in
    delivery order) the frame that delivered it, its unwrapped counter, time (s), counts
    ``(K, 3 kinds: gyr, acc, mag, 3)``, status and config row (its scales); then the assembler's
    incomplete samples, and per node (64) the samples dropped for want of a config, lost,
    duplicates, late and resyncs; and the clock jumps."""
    max_gap_s, max_late_run, drift_ppm, jump_s = tp[0], np.int64(tp[1]), tp[2], tp[3]
    F = len(op)
    out_f = np.empty(F, np.int64)
    out_u = np.empty(F, np.int64)
    out_t = np.empty(F)
    out_c = np.empty((F, 3, 3), np.int16)
    out_s = np.empty(F, np.uint8)
    out_cfg = np.empty(F, np.int64)
    # the assembler: per node the pending counter (-1: none), the axes in (bits) and their counts
    p_cnt = np.full(64, -1, np.int64)
    p_mask = np.zeros(64, np.int64)
    p_val = np.zeros((64, 3, 3), np.int16)
    # the timelines
    u_max = np.full(64, -1, np.int64)
    window = np.zeros(64, np.uint64)
    offset = np.zeros(64)
    anchor_t = np.zeros(64)
    late_run = np.zeros(64, np.int64)
    last_t = np.full(64, -np.inf)
    rate = np.zeros(64)
    cfg = np.full(64, -1, np.int64)
    no_config = np.zeros(64, np.int64)
    lost = np.zeros(64, np.int64)
    dups = np.zeros(64, np.int64)
    late = np.zeros(64, np.int64)
    resyncs = np.zeros(64, np.int64)
    vals = np.zeros((3, 3), np.int16)
    one = np.uint64(1)
    incomplete = 0
    jumps = 0
    pos = 0
    for f in range(F):
        n = node[f]
        p = pay[f]
        if op[f] == _OP_CONFIG:
            r = arg[f]
            rate[n] = cfg_rate[r]
            cfg[n] = r
            if cfg_reset[r]:
                forget_node(n, u_max, window, late_run, last_t)
            continue
        if op[f] == _OP_CLASSIC:
            cnt = np.int64(buf[p + 6]) | (np.int64(buf[p + 7]) << 8)
            if p_cnt[n] != cnt:
                if p_cnt[n] >= 0:
                    incomplete += 1
                p_cnt[n] = cnt
                p_mask[n] = 0
            a = arg[f]
            for j in range(3):
                p_val[n, a, j] = _i16(buf, p + 2 * j)
            p_mask[n] |= 1 << a
            if p_mask[n] != 7:
                continue
            p_cnt[n] = -1
            vals[:, :] = p_val[n]
            status = _MAG_VALID
        else:
            cnt = np.int64(buf[p]) | (np.int64(buf[p + 1]) << 8)
            status = np.int64(buf[p + 2])
            for j in range(3):
                vals[1, j] = _i16(buf, p + 4 + 2 * j)  # acc, gyr, mag in the frame
                vals[0, j] = _i16(buf, p + 10 + 2 * j)
                vals[2, j] = _i16(buf, p + 16 + 2 * j)
        if rate[n] <= 0:  # a node with no config yet: dropped, counted
            no_config[n] += 1
            continue
        # NodeTimelines.process of one sample
        fresh = u_max[n] < 0
        if (status & _RESET) != 0 and not fresh:
            forget_node(n, u_max, window, late_run, last_t)
            resyncs[n] += 1
            fresh = True
        d = ((cnt - (u_max[n] & 0xFFFF) + 32768) & 0xFFFF) - 32768
        if not fresh and (d > np.int64(max_gap_s * rate[n]) or late_run[n] >= max_late_run):
            resyncs[n] += 1
            forget_node(n, u_max, window, late_run, last_t)
            fresh = True
        if fresh:
            u = cnt
            d = 1
        else:
            u = u_max[n] + d
        if d <= 0:  # not forward: a duplicate if its window bit is set, else late
            kb = -d
            bit = (window[n] >> np.uint64(kb)) & one if kb < 64 else np.uint64(0)
            if bit != 0:
                dups[n] += 1
                late_run[n] = 0
            else:
                late[n] += 1
                late_run[n] += 1
                if kb < 64:
                    window[n] |= one << np.uint64(kb)
            continue
        if not fresh:
            lost[n] += d - 1
        window[n] = (window[n] << np.uint64(d) if d < 64 else np.uint64(0)) | one
        u_max[n] = u
        late_run[n] = 0
        # anchor the offset on the frame's receive time
        if anchor_node(n, recv[f], u_max, rate, offset, anchor_t, last_t, drift_ppm, jump_s):
            jumps += 1
        t = offset[n] + u / rate[n]
        floor = last_t[n] + 0.5 / rate[n]
        if t < floor:
            t = floor
        last_t[n] = t
        out_f[pos] = f
        out_u[pos] = u
        out_t[pos] = t
        out_c[pos] = vals
        out_s[pos] = status
        out_cfg[pos] = cfg[n]
        pos += 1
    return (
        out_f[:pos],
        out_u[:pos],
        out_t[:pos],
        out_c[:pos],
        out_s[:pos],
        out_cfg[:pos],
        incomplete,
        no_config,
        lost,
        dups,
        late,
        resyncs,
        jumps,
    )


def _bus_configs(gw: GatewayState, at: np.ndarray, node: np.ndarray, payload: np.ndarray, cfgs: dict):
    """The config frames ``at`` of one bus (file order) taken by its gateway ``gw`` as
    :meth:`Ingest.set_node_config` takes them: ``(frames kept, rate, lsb (R, 3), reset)`` per
    kept frame, and the frames dropped over the node cap. A node's frame equal to its previous
    one is skipped: the same config again changes nothing. A node refused once is refused for
    good (no node is forgotten without expiry), so every frame of it counts over the cap."""
    order = np.lexsort((np.arange(len(at)), node))
    n_s, p_s = node[order], payload[order]
    repeat = np.zeros(len(at), bool)
    repeat[order[1:]] = (n_s[1:] == n_s[:-1]) & (p_s[1:] == p_s[:-1])
    kept, rates, lsbs, resets = [], [], [], []
    refused = set()
    for i in np.flatnonzero(~repeat).tolist():
        cfg = cfgs[int(at[i])]
        if cfg.node in refused or not gw.admits(cfg.node):
            refused.add(cfg.node)
            continue
        gw.announced[cfg.node] = cfg.segment
        resets.append(gw.set_config(cfg))
        kept.append(i)
        rates.append(float(gw.rate[cfg.node]))
        lsbs.append(gw.lsb[cfg.node].copy())
    return (
        np.asarray(kept, np.int64),
        np.asarray(rates, float),
        np.asarray(lsbs, float).reshape(-1, 3),
        np.asarray(resets, bool),
        int(np.isin(node, list(refused)).sum()),
    )


def read_can(data: bytes, hdr: np.ndarray, pay: np.ndarray, params, *, counts: bool = False) -> CanBatch:
    """The samples a replay of the CAN records of a raw file into a fresh ``Ingest(params)``
    delivers. ``data``: the file's bytes; ``hdr``, ``pay``: its records' headers and payload
    starts (:func:`backend.ingest.raw_batch.read_records`), all of them CAN frames; ``params``: the
    :class:`~backend.ingest.hub.IngestParams` (no ``assume_config``, no expiry); ``counts``: the
    int16 counts and their scales in place of the SI arrays, as
    :class:`~backend.ingest.raw_batch.RawBatch` holds them."""
    if params.assume_config is not None or params.gateway_timeout_s is not None:
        raise ValueError("the batch reader replays with the default configs and no expiry")
    buf = np.frombuffer(data, np.uint8)
    pay = np.asarray(pay, np.int64)
    bad: dict[str, int] = {}
    why = _bad_reasons(buf, hdr, pay)
    for code in range(1, len(_REASONS)):
        _count(bad, _REASONS[code].value, (why == code).sum())
    kind = (hdr["can_id"].astype(np.int64) >> 6) & 31
    good = why == 0
    at_cfg = np.flatnonzero(good & (kind == int(Kind.CONFIG)))
    cfgs = _configs(data, hdr, pay, at_cfg, bad)
    good[at_cfg] = False
    good[np.fromiter(cfgs, np.int64, len(cfgs))] = True
    # the buses in the order their first good frame came; beyond the cap, dropped
    channel = hdr["channel"].astype(np.int64)
    on = channel[good]
    if len(on) and (on == on[0]).all():  # the usual case: one bus
        ids = on[:1]
    else:
        ids, first = np.unique(on, return_index=True)
        ids = ids[np.argsort(first)]
    over = good & np.isin(channel, ids[params.max_gateways :])
    _count(bad, Reason.TOO_MANY_GATEWAYS.value, over.sum())
    node_all = (hdr["can_id"].astype(np.int64) & 0x3F).astype(np.int64)
    tp = np.array(
        [
            params.timing.max_gap_s,
            params.timing.max_late_run,
            params.timing.anchor_drift_ppm,
            params.timing.clock_jump_s,
        ]
    )
    columns, configs = {}, {}
    events = {"incomplete": 0, "lost": 0, "duplicates": 0, "late": 0, "resyncs": 0, "no_config": {}}
    jumps = 0
    for gid in ids[: params.max_gateways].tolist():
        mine = good & (channel == gid)
        at_c = np.flatnonzero(mine & (kind == int(Kind.CONFIG)))
        gw = GatewayState(gid, params, 0.0)
        payload = buf[pay[at_c][:, None] + np.arange(8)].copy().view("<u8")[:, 0]
        kept, rates, lsbs, resets, n_over = _bus_configs(gw, at_c, node_all[at_c], payload, cfgs)
        if n_over:
            events["over_node_cap"] = events.get("over_node_cap", 0) + n_over
        is_sample = mine & ((_AXIS[kind] >= 0) | (kind == int(Kind.FD_SAMPLE)))
        is_sample[at_c[kept]] = True
        at = np.flatnonzero(is_sample)
        op = np.where(kind[at] == int(Kind.FD_SAMPLE), _OP_FD, _OP_CLASSIC).astype(np.int8)
        arg = _AXIS[kind[at]]
        is_cfg = np.searchsorted(at, at_c[kept])
        op[is_cfg] = _OP_CONFIG
        arg[is_cfg] = np.arange(len(kept))
        recv = hdr["recv_time"][at].astype(float)
        out_f, out_u, out_t, out_c, out_s, out_cfg, inc, no_cfg, lost, dups, late, res, kj = _frames(
            buf, pay[at], op, node_all[at], arg, recv, rates, resets, tp
        )
        jumps += int(kj)
        events["incomplete"] += int(inc)
        events["lost"] += int(lost.sum())
        events["duplicates"] += int(dups.sum())
        events["late"] += int(late.sum())
        events["resyncs"] += int(res.sum())
        events["no_config"].update({(gid, int(n)): int(no_cfg[n]) for n in np.flatnonzero(no_cfg)})
        configs.update({(gid, c.node): c for c in gw.configs if c is not None})
        node = node_all[at[out_f]]
        by_node = np.argsort(node, kind="stable")
        node = node[by_node]
        cuts = (np.flatnonzero(np.diff(node)) + 1).tolist()
        for a, b in zip([0, *cuts], [*cuts, len(node)], strict=True):
            if a == b:
                continue
            sel = by_node[a:b]
            lsb = lsbs[out_cfg[sel]]
            col = {"t": out_t[sel], "counter": out_u[sel], "status": out_s[sel], "recv": recv[out_f[sel]]}
            if counts:
                col["counts"], col["lsb"] = out_c[sel], node_scales(lsb)
            else:
                c = out_c[sel]
                col.update(gyr=c[:, 0] * lsb[:, 0:1], acc=c[:, 1] * lsb[:, 1:2], mag=c[:, 2] * lsb[:, 2:3])
            columns[(gid, int(node[a]))] = col
    return CanBatch(columns, configs, jumps, dict(sorted(bad.items())), events)
