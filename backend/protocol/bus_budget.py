"""Bus budget of protocol v1: how many nodes at which rate fit a link (``docs/protocol.md``).

Worst-case bit stuffing; a link is planned at ``max_load`` (default 70 %) of its capacity.
"""

from __future__ import annotations

from backend.protocol.can_codec import FD_SAMPLE_BYTES
from backend.protocol.layout import SAMPLE_DTYPE, UDP_CRC_BYTES, UDP_HEADER_BYTES, UDP_MAX_SAMPLES

__all__ = [
    "classic_frame_bits",
    "fd_frame_time_s",
    "classic_sample_time_s",
    "max_nodes_classic",
    "max_nodes_fd",
    "udp_bits_per_s",
    "budget_rows",
]


def classic_frame_bits(data_bytes: int = 8) -> int:
    """Bits on the wire of a CAN 2.0A frame, worst-case stuffing, with the 3-bit intermission."""
    stuffed = 1 + 11 + 1 + 1 + 1 + 4 + 8 * data_bytes + 15  # SOF .. CRC: subject to stuffing
    return stuffed + (stuffed - 1) // 4 + 1 + 2 + 7 + 3  # + CRC delimiter, ACK, EOF, IFS


def fd_frame_time_s(
    data_bytes: int = FD_SAMPLE_BYTES, nominal_bps: float = 1e6, data_bps: float = 2e6
) -> float:
    """Time of a CAN FD frame with bit-rate switch (11-bit id), worst-case stuffing."""
    arb = 1 + 11 + 1 + 1 + 1 + 1 + 1  # SOF, id, RRS, IDE, FDF, res, BRS
    arb += arb // 4
    crc = 17 if data_bytes <= 16 else 21
    data = 1 + 4 + 8 * data_bytes  # ESI, DLC, data: dynamic stuffing
    data += data // 4 + 4 + crc + (4 + crc) // 4 + 1  # + stuff count, CRC, fixed stuff bits, CRC delimiter
    tail = 2 + 7 + 3  # ACK, EOF, IFS at the nominal rate
    return (arb + tail) / nominal_bps + data / data_bps


def classic_sample_time_s(bitrate: float = 1e6) -> float:
    """Bus time of one sample on classic CAN: three 8-byte frames."""
    return 3 * classic_frame_bits(8) / bitrate


def max_nodes_classic(rate_hz: float, bitrate: float = 1e6, max_load: float = 0.7) -> int:
    return min(64, int(max_load / (rate_hz * classic_sample_time_s(bitrate))))


def max_nodes_fd(
    rate_hz: float, nominal_bps: float = 1e6, data_bps: float = 2e6, max_load: float = 0.7
) -> int:
    return min(64, int(max_load / (rate_hz * fd_frame_time_s(FD_SAMPLE_BYTES, nominal_bps, data_bps))))


def udp_bits_per_s(
    n_nodes: int, rate_hz: float, batch_ticks: int = 1, link_overhead_bytes: int = 28 + 42
) -> float:
    """Bits per second on a WiFi link (IPv4+UDP 28 bytes, 802.11 MAC+LLC ~42 bytes per datagram)."""
    per_dg = max(1, min(UDP_MAX_SAMPLES, n_nodes * batch_ticks))
    samples_per_s = n_nodes * rate_hz
    dgs_per_s = samples_per_s / per_dg
    payload = samples_per_s * SAMPLE_DTYPE.itemsize + dgs_per_s * (
        UDP_HEADER_BYTES + UDP_CRC_BYTES + link_overhead_bytes
    )
    return 8 * payload


def budget_rows(rates=(60, 100, 200)) -> list[tuple]:
    """``(link, rate, max nodes)`` rows of the budget table."""
    rows = []
    for r in rates:
        rows.append(("classic 1 Mbit/s (3 frames/sample)", r, max_nodes_classic(r)))
        rows.append(("FD 1 / 2 Mbit/s (1 frame/sample)", r, max_nodes_fd(r, 1e6, 2e6)))
        rows.append(("FD 1 / 5 Mbit/s", r, max_nodes_fd(r, 1e6, 5e6)))
    return rows


if __name__ == "__main__":  # pragma: no cover
    print(f"classic frame {classic_frame_bits()} bits; sample {classic_sample_time_s() * 1e6:.0f} us")
    print(
        f"FD 24-byte frame: 1/2 Mbit/s {fd_frame_time_s() * 1e6:.0f} us, 1/5 Mbit/s {fd_frame_time_s(24, 1e6, 5e6) * 1e6:.0f} us"
    )
    for row in budget_rows():
        print(row)
    for n, r in ((15, 100), (45, 100), (64, 200)):
        print(f"UDP {n} nodes {r} Hz: {udp_bits_per_s(n, r) / 1e6:.2f} Mbit/s")
