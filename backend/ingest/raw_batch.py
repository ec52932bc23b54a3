"""A whole raw file (:mod:`backend.ingest.raw_file`) decoded at once: the samples a replay through
:class:`backend.ingest.hub.Ingest` delivers, exactly, at the speed of numpy.

The per-packet path (:func:`backend.ingest.replay_source.replay_into`) stays the reference; this
is the same rules on arrays, for offline processing (exports, plots, reprocessing):

- the records are found and their CRCs checked in one pass; a torn or corrupt record ends the
  file there, as :func:`~backend.ingest.raw_file.read_raw` does;
- the samples datagrams are checked (every rule of
  :func:`~backend.protocol.udp_codec.decode_datagram`) and their records gathered in numpy;
  any other datagram (a hello, a status, a bad one) goes through ``decode_datagram`` itself;
- per gateway, the clock guard (:class:`~backend.ingest.clock_guard.ClockGuard`: epochs,
  quarantine), the reboot rule and the jitter buffer (:class:`~backend.ingest.timing.ReorderBuffer`:
  reordering, gaps, restarts) are the ingest's own objects, run per datagram only where something
  happens: a run of in-sequence datagrams whose clocks each fit the one before passes them
  unchanged, so it is taken at once (:meth:`~backend.ingest.clock_guard.ClockGuard.trust_run`);
- the sample timelines (counter unwrapping, duplicates, late samples, node resets, the clock
  offset's minimum filter: :meth:`~backend.ingest.timing.NodeTimelines.process`) run in one
  numba kernel over the datagrams in the order the jitter buffer released them.

A file of CAN frames only (records RAW_CAN, RAW_CAN_FD) is decoded by :mod:`backend.ingest.can_batch`
with the same rules; a file that mixes kinds, or holds SlimeVR datagrams, is read through the
reference path (:func:`read_batch` says so with None).

This module is long because the record walk, the datagram checks, the per-gateway datagram rules
and the timeline kernel are one replay: each hands the next arrays only it knows the layout of.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numba
import numpy as np

from backend.ingest.can_batch import read_can
from backend.ingest.clock_guard import QUARANTINE_REASON, plausible_steps
from backend.ingest.gateways import GatewayState
from backend.ingest.samples import RAW_CAN, RAW_CAN_FD, RAW_UDP
from backend.ingest.timeline_kernel import anchor_node, forget_node, node_scales
from backend.protocol.layout import (
    HELLO_DTYPE,
    MAX_NODE_ID,
    SAMPLE_DTYPE,
    STATUS_DTYPE,
    STATUS_KNOWN_BITS,
    UDP_CRC_BYTES,
    UDP_HEADER_BYTES,
    UDP_HEADER_DTYPE,
    UDP_MAGIC,
    UDP_MAX_BYTES,
    VERSION,
    DecodeError,
    MsgType,
    Reason,
    Status,
)
from backend.protocol.udp_codec import decode_datagram

__all__ = ["RECORD_DTYPE", "RawBatch", "read_records", "read_batch", "crc32s"]

#: the 18-byte record header of :mod:`backend.ingest.raw_file`
RECORD_DTYPE = np.dtype(
    [
        ("length", "<u2"),
        ("kind", "u1"),
        ("flags", "u1"),
        ("recv_time", "<f8"),
        ("can_id", "<u4"),
        ("channel", "<u2"),
    ]
)
_MAGIC = b"IMUCRAW1"
_SEQ_MASK = 0xFFFFFFFF
# kernel operations, in the order the ingest would do them
_OP_DATAGRAM, _OP_CONFIG, _OP_RESET_ALL, _OP_RESET_NODE = 0, 1, 2, 3
_RESET = int(Status.RESET)


@dataclass
class RawBatch:
    """What a replay of a raw file delivers, per ``(gateway, node)``: ``columns`` maps it to the
    arrays ``t``, ``counter``, ``gyr``, ``acc``, ``mag``, ``status``, ``recv`` (as the
    :class:`~backend.ingest.samples.SampleBatch` fields, concatenated in delivery order; ``recv``
    the receive time of the packet that released each sample; read with ``counts``, the int16
    ``counts`` (K, 3 kinds: gyr, acc, mag, 3 axes) and their scales ``lsb`` (K, 3), or (1, 3)
    when one for all, in place of ``gyr``, ``acc``, ``mag``: those are ``counts * lsb``, bit for
    bit); ``configs``: the node configs
    known at the end; ``records``, ``truncated``: as :func:`~backend.ingest.raw_file.read_raw`
    fills in; ``gateway_restarts``, ``clock_jumps``, ``bad_by_reason``: the ingest's counters;
    ``events``: a CAN file's per-sample counters (:class:`~backend.ingest.can_batch.CanBatch`),
    empty for UDP."""

    columns: dict
    configs: dict
    records: int
    truncated: bool
    gateway_restarts: int
    clock_jumps: int
    bad_by_reason: dict
    events: dict = field(default_factory=dict)


@numba.njit(cache=True)
def _walk(buf):  # pragma: no cover - compiled
    """Start of every complete record (header and CRC inside the file), and whether a torn one follows."""
    n = len(buf)
    starts = np.empty(n // 22 + 1, np.int64)
    count = 0
    pos = 8
    torn = False
    while pos < n:
        if pos + 22 > n:
            torn = True
            break
        end = pos + 18 + (np.int64(buf[pos]) | (np.int64(buf[pos + 1]) << 8))
        if end + 4 > n:
            torn = True
            break
        starts[count] = pos
        count += 1
        pos = end + 4
    return starts[:count], torn


@numba.njit(cache=True)
def _gather(buf, starts, lengths):  # pragma: no cover - compiled
    """The bytes ``buf[s : s + n]`` of every ``(s, n)``, concatenated."""
    out = np.empty(lengths.sum(), np.uint8)
    k = 0
    for i in range(len(starts)):
        s = starts[i]
        for j in range(lengths[i]):
            out[k] = buf[s + j]
            k += 1
    return out


def _crc_tables() -> np.ndarray:
    """zlib's CRC-32 (reflected 0xEDB88320) tables for eight bytes at a time, ``(8, 256)``."""
    t = np.zeros((8, 256), np.int64)
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0xEDB88320 if c & 1 else c >> 1
        t[0, i] = c
    for k in range(1, 8):
        t[k] = (t[k - 1] >> 8) ^ t[0, t[k - 1] & 0xFF]
    return t


_CRC_TABLES = _crc_tables()


@numba.njit(cache=True)
def _crc32s(buf, starts, ends, t):  # pragma: no cover - compiled
    """``zlib.crc32(buf[a:b])`` of every ``(a, b)`` of ``starts``, ``ends``, eight bytes a step."""
    out = np.empty(len(starts), np.uint32)
    for r in range(len(starts)):
        c = np.int64(0xFFFFFFFF)
        i, e = starts[r], ends[r]
        while i + 8 <= e:
            lo = c ^ (np.int64(buf[i]) | (np.int64(buf[i + 1]) << 8) | (np.int64(buf[i + 2]) << 16))
            lo ^= np.int64(buf[i + 3]) << 24
            c = t[7, lo & 0xFF] ^ t[6, (lo >> 8) & 0xFF] ^ t[5, (lo >> 16) & 0xFF] ^ t[4, (lo >> 24) & 0xFF]
            c ^= t[3, buf[i + 4]] ^ t[2, buf[i + 5]] ^ t[1, buf[i + 6]] ^ t[0, buf[i + 7]]
            i += 8
        while i < e:
            c = t[0, (c ^ buf[i]) & 0xFF] ^ (c >> 8)
            i += 1
        out[r] = c ^ 0xFFFFFFFF
    return out


def crc32s(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """``zlib.crc32(buf[a:b])`` of every span (``buf`` uint8; ``starts``, ``ends`` int64), uint32,
    in one compiled loop instead of a Python call a record."""
    return _crc32s(buf, np.asarray(starts, np.int64), np.asarray(ends, np.int64), _CRC_TABLES)


def read_records(data: bytes) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(headers, payload starts, truncated)`` of the records of a raw file's bytes, up to the
    first torn or corrupt one. ValueError if ``data`` does not start with the file magic."""
    if data[:8] != _MAGIC:
        raise ValueError(f"not an imucap raw file (no {_MAGIC!r} magic)")
    buf = np.frombuffer(data, np.uint8)
    starts, torn = _walk(buf)
    hdr = _gather(buf, starts, np.full(len(starts), RECORD_DTYPE.itemsize, np.int64)).view(RECORD_DTYPE)
    ends = starts + RECORD_DTYPE.itemsize + hdr["length"]
    stored = np.frombuffer(_gather(buf, ends, np.full(len(ends), 4, np.int64)).tobytes(), "<u4")
    crc = crc32s(buf, starts, ends)
    bad = np.flatnonzero(crc != stored)
    if len(bad):
        torn = True
        hdr, starts = hdr[: bad[0]], starts[: bad[0]]
    return hdr, starts + RECORD_DTYPE.itemsize, bool(torn)


def _udp_datagrams(buf: np.ndarray, data: bytes, hdr: np.ndarray, pay: np.ndarray, udp: np.ndarray):
    """Of the UDP records ``udp`` (indices into ``hdr``/``pay``): the mask of the samples datagrams
    that pass every rule of :func:`~backend.protocol.udp_codec.decode_datagram`, their headers
    and sample records (concatenated, :data:`SAMPLE_DTYPE`); and the mask of the hello and status
    datagrams whose header, length and CRC pass (their records decide the rest)."""
    length = hdr["length"][udp].astype(np.int64)
    cand = np.flatnonzero((length >= UDP_HEADER_BYTES + UDP_CRC_BYTES) & (length <= UDP_MAX_BYTES))
    h = _gather(buf, pay[udp[cand]], np.full(len(cand), UDP_HEADER_BYTES, np.int64)).view(UDP_HEADER_DTYPE)
    count = h["count"].astype(np.int64)
    itemsize = np.array([0, SAMPLE_DTYPE.itemsize, HELLO_DTYPE.itemsize, STATUS_DTYPE.itemsize, 0, 0])
    mtype = np.minimum(h["type"], 5)
    good = (
        (h["magic"] == UDP_MAGIC)
        & (h["version"] == VERSION)
        & (itemsize[mtype] > 0)
        & (h["flags"] == 0)
        & (length[cand] == UDP_HEADER_BYTES + count * itemsize[mtype] + UDP_CRC_BYTES)
    )
    g = np.flatnonzero(good)
    starts = pay[udp[cand[g]]]
    ends = starts + length[cand[g]] - UDP_CRC_BYTES
    stored = np.frombuffer(_gather(buf, ends, np.full(len(ends), 4, np.int64)).tobytes(), "<u4")
    crc = crc32s(buf, starts, ends)
    good[g[crc != stored]] = False
    sealed = np.zeros(len(udp), bool)
    sealed[cand[good & (mtype != int(MsgType.SAMPLES))]] = True
    good &= mtype == int(MsgType.SAMPLES)
    g = np.flatnonzero(good)
    rec = _gather(buf, pay[udp[cand[g]]] + UDP_HEADER_BYTES, count[g] * SAMPLE_DTYPE.itemsize).view(
        SAMPLE_DTYPE
    )
    # per datagram: no node id above 63, no reserved status bit
    n_rec = count[g]
    first = np.cumsum(n_rec) - n_rec
    full = n_rec > 0
    bad_rec = (rec["node"] > MAX_NODE_ID) | ((rec["status"] & (0xFF & ~STATUS_KNOWN_BITS)) != 0)
    bad_dg = np.zeros(len(g), bool)
    if full.any():
        bad_dg[full] = np.logical_or.reduceat(bad_rec, first[full])
    if bad_dg.any():  # rare: drop those datagrams' records, decode_datagram names their fault
        rec = rec[np.repeat(~bad_dg, n_rec)]
        g = g[~bad_dg]
    mask = np.zeros(len(udp), bool)
    mask[cand[g]] = True
    return mask, h[g], rec, sealed


def _decoder():
    """:func:`decode_datagram` of datagrams (bytes), given whether its header, length and CRC are
    known to pass: then only its records can fail, so a hello or status whose records were seen
    before is not decoded again (a gateway re-sends the same hello every second)."""
    seen: dict[tuple, object] = {}

    def decode(payload: bytes, sealed: bool):
        if not sealed:
            return decode_datagram(payload)
        key = (payload[5], payload[UDP_HEADER_BYTES:-UDP_CRC_BYTES])
        hit = seen.get(key)
        if hit is None:
            try:
                hit = seen[key] = decode_datagram(payload)
            except DecodeError as exc:
                hit = seen[key] = exc
        if isinstance(hit, DecodeError):
            raise hit
        head = np.frombuffer(payload, UDP_HEADER_DTYPE, count=1)[0]
        return replace(
            hit,
            gateway_id=int(head["gateway_id"]),
            seq=int(head["seq"]),
            gateway_time_us=int(head["gateway_time_us"]),
        )

    return decode


class _Ops:
    """The kernel's operations of one gateway, in the ingest's order (chunks of arrays)."""

    def __init__(self):
        self.chunks: list[tuple] = []
        self.pending: list[tuple] = []

    def one(self, code: int, a: int, b: int = 0, now: float = 0.0, rate: float = 0.0, lsb=(0.0, 0.0, 0.0)):
        self.pending.append((code, a, b, now, rate, *lsb))

    def _flush(self) -> None:
        if self.pending:
            code, a, b, now, rate, *lsb = zip(*self.pending, strict=True)
            self.chunks.append(
                (
                    np.array(code, np.int8),
                    np.array(a, np.int64),
                    np.array(b, np.int64),
                    np.array(now, float),
                    np.array(rate, float),
                    np.array(lsb, float).T.reshape(-1, 3),
                )
            )
            self.pending = []

    def run(self, dg: np.ndarray, time_us: np.ndarray, now: np.ndarray) -> None:
        self._flush()
        n = len(dg)
        self.chunks.append(
            (np.full(n, _OP_DATAGRAM, np.int8), dg, time_us, now, np.zeros(n), np.zeros((n, 3)))
        )

    def arrays(self) -> tuple:
        self._flush()
        if not self.chunks:
            self.run(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        return tuple(np.concatenate([c[k] for c in self.chunks]) for k in range(6))


@numba.njit(cache=True)
def _timelines(code, arg, time_us, now, op_rate, op_lsb, dg_start, dg_count, node_s, counter_s, status_s, tp):
    """:meth:`NodeTimelines.process` of every datagram op in order (configs and resets between
    them), per sample. ``tp``: max_gap_s, max_late_run, anchor_drift_ppm, clock_jump_s.
    Returns, per delivered sample in delivery order: its index in ``node_s``, unwrapped counter,
    time (s), the releasing packet's receive time and the config op that set the node's scale
    factors (an index into ``op_lsb``: a number a sample, not its three scales); and the number
    of clock jumps."""
    max_gap_s, max_late_run, drift_ppm, jump_s = tp[0], np.int64(tp[1]), tp[2], tp[3]
    total = 0
    for o in range(len(code)):
        if code[o] == _OP_DATAGRAM:
            total += dg_count[arg[o]]
    out_i = np.empty(total, np.int64)
    out_u = np.empty(total, np.int64)
    out_t = np.empty(total)
    out_now = np.empty(total)
    out_cfg = np.empty(total, np.int32)  # the config op whose scales (gyr, acc, mag) it has
    u_max = np.full(64, -1, np.int64)
    window = np.zeros(64, np.uint64)
    offset = np.zeros(64)
    anchor_t = np.zeros(64)
    late_run = np.zeros(64, np.int64)
    last_t = np.full(64, -np.inf)
    rate = np.zeros(64)
    cfg = np.zeros(64, np.int32)
    done = np.zeros(64, np.bool_)
    k_u = np.empty(65536, np.int64)
    k_i = np.empty(65536, np.int64)
    k_keep = np.empty(65536, np.bool_)
    one = np.uint64(1)
    pos = 0
    jumps = 0
    for o in range(len(code)):
        c = code[o]
        if c == _OP_CONFIG:
            n = arg[o]
            rate[n] = op_rate[o]
            cfg[n] = o
            continue
        if c == _OP_RESET_ALL or c == _OP_RESET_NODE:
            lo = 0 if c == _OP_RESET_ALL else arg[o]
            hi = 64 if c == _OP_RESET_ALL else arg[o] + 1
            for n in range(lo, hi):
                forget_node(n, u_max, window, late_run, last_t)
            continue
        s0 = dg_start[arg[o]]
        anchor = time_us[o] * 1e-6
        m = 0
        for s in range(s0, s0 + dg_count[arg[o]]):
            if rate[node_s[s]] > 0:  # samples of nodes without a config are dropped
                k_i[m] = s
                m += 1
        for k in range(m):
            s = k_i[k]
            n = np.int64(node_s[s])
            cnt = np.int64(counter_s[s])
            fresh = u_max[n] < 0
            if (status_s[s] & _RESET) != 0 and not fresh:  # the first sample after a node reset
                forget_node(n, u_max, window, late_run, last_t)
                fresh = True
            d = ((cnt - (u_max[n] & 0xFFFF) + 32768) & 0xFFFF) - 32768
            if not fresh and (d > np.int64(max_gap_s * rate[n]) or late_run[n] >= max_late_run):
                forget_node(n, u_max, window, late_run, last_t)
                fresh = True
            if fresh:
                u = cnt
                d = 1
            else:
                u = u_max[n] + d
            k_u[k] = u
            k_keep[k] = d > 0
            if d > 0:
                w = window[n] << np.uint64(d) if d < 64 else np.uint64(0)
                window[n] = w | one
                u_max[n] = u
                late_run[n] = 0
            else:
                kb = -d
                bit = (window[n] >> np.uint64(kb)) & one if kb < 64 else np.uint64(0)
                if bit != 0:
                    late_run[n] = 0
                else:
                    late_run[n] += 1
                    if kb < 64:
                        window[n] |= one << np.uint64(kb)
        for k in range(m):  # anchor the offsets on the newest delivered sample of each node
            n = np.int64(node_s[k_i[k]])
            if not k_keep[k] or done[n]:
                continue
            done[n] = True
            if anchor_node(n, anchor, u_max, rate, offset, anchor_t, last_t, drift_ppm, jump_s):
                jumps += 1
        for k in range(m):
            n = np.int64(node_s[k_i[k]])
            done[n] = False
            if not k_keep[k]:
                continue
            t = offset[n] + k_u[k] / rate[n]
            floor = last_t[n] + 0.5 / rate[n]
            if t < floor:
                t = floor
            last_t[n] = t
            out_i[pos] = k_i[k]
            out_u[pos] = k_u[k]
            out_t[pos] = t
            out_now[pos] = now[o]
            out_cfg[pos] = cfg[n]
            pos += 1
    return out_i[:pos], out_u[:pos], out_t[:pos], out_now[:pos], out_cfg[:pos], jumps


class _Gateway:
    """One gateway's datagrams through the ingest's own clock guard, reboot rule and jitter
    buffer, giving the kernel's operations. ``ev``: its datagrams in file order (``fast``: a
    checked samples datagram, ``ref``: its index among them, else into ``decoded``)."""

    def __init__(self, state: GatewayState, ev: dict, decoded: list, params, bad: dict):
        self.gw, self.ev, self.decoded, self.params, self.bad = state, ev, decoded, params, bad
        self.ops = _Ops()
        self.clock_jumps = 0
        state.reorder.request_missing = 0  # a replay answers no one: no NACKs

    def _emit(self, out, now: float) -> None:
        if isinstance(out, tuple):  # ("restart", item): the gateway's sequence numbers started over
            self.ops.one(_OP_RESET_ALL, 0)
            out = out[1]
        j, time_us = out
        ref = int(self.ev["ref"][j])
        if self.ev["fast"][j]:
            self.ops.one(_OP_DATAGRAM, ref, time_us, now)
            return
        dg = self.decoded[ref]
        if dg.type is not MsgType.HELLO:
            return
        for cfg in dg.configs:
            if self.gw.configs[cfg.node] == cfg or not self.gw.admits(cfg.node):
                continue  # the same again changes nothing
            changed = self.gw.set_config(cfg)
            self.ops.one(_OP_CONFIG, cfg.node, 0, now, float(cfg.rate_hz), tuple(self.gw.lsb[cfg.node]))
            if changed:
                self.ops.one(_OP_RESET_NODE, cfg.node)

    def _links(self, shift: float) -> np.ndarray:
        """Indices of the datagrams that do not continue a run from the one before."""
        ev = self.ev
        fast, seq = ev["fast"], ev["seq"]
        link = plausible_steps(ev["raw_f"], ev["recv"], shift, self.gw.clock.params.window_s)
        link[1:] &= fast[1:] & fast[:-1] & (seq[1:] == (seq[:-1] + 1) & _SEQ_MASK)
        return np.flatnonzero(~link)

    def run(self, last_recv: float) -> None:
        ev, gw = self.ev, self.gw
        clock, reorder = gw.clock, gw.reorder
        fast, seq, raw, raw_f, recv = ev["fast"], ev["seq"], ev["raw"], ev["raw_f"], ev["recv"]
        n = len(seq)
        shift, breaks = None, None
        jump_s = self.params.clock_jump_s
        j = 0
        while j < n:
            if (
                fast[j]
                and not reorder.held
                and not clock.holding
                and reorder.next_seq == int(seq[j])
                and clock.plausible(float(raw_f[j]), float(recv[j]))
            ):  # a run: each datagram in sequence and plausible after the one before
                if shift != clock.shift_us:
                    shift = clock.shift_us
                    breaks = self._links(shift)
                e = breaks[np.searchsorted(breaks, j, "right")] if breaks[-1] > j else n
                time_us = clock.trust_run(raw_f[j:e], recv[j:e], int(seq[e - 1]))
                reorder.next_seq = (int(seq[e - 1]) + 1) & _SEQ_MASK
                gw.last_time_us = max(gw.last_time_us, int(time_us.max()))
                self.ops.run(ev["ref"][j:e], time_us, recv[j:e])
                j = e
                continue
            before = clock.quarantined
            now = float(recv[j])
            for item, time_us, epoch in clock.admit(j, int(raw[j]), now, int(seq[j]), not fast[j]):
                restart, jumped = gw.restarted(int(seq[item]), time_us, epoch, jump_s)
                self.clock_jumps += int(jumped)
                for out in reorder.push(int(seq[item]), [item, time_us], now, restart):
                    self._emit(out, now)
            if clock.quarantined > before:
                self.bad[QUARANTINE_REASON] = self.bad.get(QUARANTINE_REASON, 0) + clock.quarantined - before
            j += 1
        for out in reorder.flush(last_recv, force=True):
            self._emit(out, last_recv)


def read_batch(path: str | Path, params=None, *, counts: bool = False) -> RawBatch | None:
    """The samples a replay of the raw file ``path`` into a fresh ``Ingest(params)`` delivers
    (:class:`RawBatch`); None if the file holds anything but imucap UDP datagrams only or CAN
    frames only (:func:`backend.ingest.can_batch.read_can`): SlimeVR datagrams, or UDP and CAN
    mixed, are replayed through the reference path. ValueError if the file is not a raw file. ``params``: the
    :class:`~backend.ingest.hub.IngestParams` (default ones). ``counts``: each node's int16
    counts and scales in place of the SI arrays (a quarter of the memory; :class:`RawBatch`)."""
    from backend.ingest.hub import IngestParams

    params = params or IngestParams()
    if params.assume_config is not None or params.gateway_timeout_s is not None:
        raise ValueError("the batch reader replays with the default configs and no expiry")
    data = Path(path).read_bytes()
    try:
        hdr, pay, truncated = read_records(data)
    except ValueError:
        raise ValueError(f"{path} is not an imucap raw file (no {_MAGIC!r} magic)") from None
    if len(hdr) and np.isin(hdr["kind"], (RAW_CAN, RAW_CAN_FD)).all():
        can = read_can(data, hdr, pay, params, counts=counts)
        return RawBatch(
            can.columns, can.configs, len(hdr), truncated, 0, can.clock_jumps, can.bad_by_reason, can.events
        )
    if (hdr["kind"] != RAW_UDP).any():
        return None
    buf = np.frombuffer(data, np.uint8)
    bad: dict[str, int] = {}
    udp = np.flatnonzero(hdr["kind"] == RAW_UDP)
    fast, h, rec, sealed = _udp_datagrams(buf, data, hdr, pay, udp)
    decode = _decoder()
    n_rec = h["count"].astype(np.int64)
    dg_start = np.cumsum(n_rec) - n_rec
    # every other datagram through the reference decoder, in file order
    decoded, slow_gw, slow_seq, slow_raw, slow_at = [], [], [], [], []
    for i in np.flatnonzero(~fast).tolist():
        a = int(pay[udp[i]])
        try:
            dg = decode(data[a : a + int(hdr["length"][udp[i]])], bool(sealed[i]))
        except DecodeError as exc:
            bad[exc.reason.value] = bad.get(exc.reason.value, 0) + 1
            continue
        except Exception:  # noqa: BLE001 - as the ingest: a decoder bug drops the packet
            bad[Reason.DECODER_ERROR.value] = bad.get(Reason.DECODER_ERROR.value, 0) + 1
            continue
        if dg.type is MsgType.NACK:
            bad[Reason.BAD_TYPE.value] = bad.get(Reason.BAD_TYPE.value, 0) + 1
            continue
        slow_at.append(i)
        slow_gw.append(dg.gateway_id)
        slow_seq.append(dg.seq)
        slow_raw.append(dg.gateway_time_us)
        decoded.append(dg)
    fast_at = np.flatnonzero(fast)
    at = np.concatenate([fast_at, np.asarray(slow_at, np.int64)])
    order = np.argsort(at, kind="stable")
    ev_all = {
        "at": at[order],
        "fast": np.r_[np.ones(len(fast_at), bool), np.zeros(len(slow_at), bool)][order],
        "ref": np.r_[np.arange(len(fast_at)), np.arange(len(slow_at))][order],
        "gw": np.r_[h["gateway_id"].astype(np.int64), np.asarray(slow_gw, np.int64)][order],
        "seq": np.r_[h["seq"].astype(np.int64), np.asarray(slow_seq, np.int64)][order],
        "raw": np.r_[h["gateway_time_us"], np.asarray(slow_raw, np.uint64)][order],
    }
    ev_all["raw_f"] = ev_all["raw"].astype(float)
    ev_all["recv"] = hdr["recv_time"][udp][ev_all["at"]]
    last_recv = float(hdr["recv_time"][-1]) if len(hdr) else 0.0
    # gateways in the order they first came; beyond the cap their datagrams are dropped
    ids, first = np.unique(ev_all["gw"], return_index=True)
    ids = ids[np.argsort(first)]
    over = np.isin(ev_all["gw"], ids[params.max_gateways :])
    if over.any():
        bad[Reason.TOO_MANY_GATEWAYS.value] = int(over.sum())
    tp = np.array(
        [
            params.timing.max_gap_s,
            params.timing.max_late_run,
            params.timing.anchor_drift_ppm,
            params.timing.clock_jump_s,
        ]
    )
    node_s, counter_s, status_s = rec["node"].copy(), rec["counter"].copy(), rec["status"].copy()
    all_counts = np.stack([rec["gyr"], rec["acc"], rec["mag"]], axis=1)  # (S, 3 kinds, 3 axes) int16
    del rec, data, buf  # from here on, only the arrays
    columns, configs = {}, {}
    restarts = jumps = 0
    for gid in ids[: params.max_gateways].tolist():
        sel = ev_all["gw"] == gid
        ev = {k: v[sel] for k, v in ev_all.items()}
        state = GatewayState(gid, params, float(ev["recv"][0]))
        g = _Gateway(state, ev, decoded, params.timing, bad)
        g.run(last_recv)
        restarts += state.reorder.restarts
        ops = g.ops.arrays()
        out_i, out_u, out_t, out_now, out_cfg, kj = _timelines(
            *ops, dg_start, n_rec, node_s, counter_s, status_s, tp
        )
        op_lsb = ops[5]
        jumps += g.clock_jumps + int(kj)
        configs.update({(gid, c.node): c for c in state.configs if c is not None})
        # every array in node order once (the delivery order within a node), each node's a slice
        by_node = np.argsort(node_s[out_i], kind="stable")
        out_i = out_i[by_node]
        node = node_s[out_i]
        cuts = (np.flatnonzero(np.diff(node)) + 1).tolist()
        parts = (
            [slice(a, b) for a, b in zip([0, *cuts], [*cuts, len(node)], strict=True)] if len(node) else []
        )
        scales = [(node_scales if counts else np.asarray)(op_lsb[out_cfg[by_node[part]]]) for part in parts]
        del out_cfg
        out_u, out_t, out_now = out_u[by_node], out_t[by_node], out_now[by_node]
        status = status_s[out_i]
        kept = all_counts[out_i]
        del out_i, by_node
        for part, scale in zip(parts, scales, strict=True):
            col = {"t": out_t[part], "counter": out_u[part], "status": status[part], "recv": out_now[part]}
            if counts:
                col["counts"], col["lsb"] = kept[part], scale
            else:
                si = kept[part] * scale[:, :, None]  # the ingest's counts x scale
                col.update(
                    gyr=np.ascontiguousarray(si[:, 0]),
                    acc=np.ascontiguousarray(si[:, 1]),
                    mag=np.ascontiguousarray(si[:, 2]),
                )
            columns[(gid, int(node[part.start]))] = col
    return RawBatch(columns, configs, len(hdr), truncated, restarts, jumps, dict(sorted(bad.items())))
