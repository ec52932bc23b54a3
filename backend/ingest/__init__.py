"""Ingest: UDP, CAN, SlimeVR and replay sources feeding one :class:`Ingest`, which decodes, timestamps,
counts and fans out samples (:class:`SampleBatch`) and raw packets (:class:`RawPacket`).

In a FastAPI lifespan::

    ingest = Ingest()
    ingest.add_raw_listener(recorder.write)        # raw packets as received
    ingest.add_sample_listener(pipeline.on_samples)  # SI samples
    sources = [UdpSource(ingest, "0.0.0.0", 9870), CanSource(ingest, "slcan", "/dev/ttyACM0")]
    for s in sources: await s.start()
    yield
    for s in sources: await s.stop()
"""

from backend.ingest.can_source import CanSource, parse_can_spec
from backend.ingest.hub import Ingest, IngestParams
from backend.ingest.raw_file import RawWriter, read_raw
from backend.ingest.replay_source import ReplaySource, replay_into
from backend.ingest.samples import RAW_CAN, RAW_CAN_FD, RAW_SLIMEVR, RAW_UDP, RawPacket, SampleBatch
from backend.ingest.slimevr_source import DEFAULT_SLIMEVR_PORT, SlimeVRSource
from backend.ingest.stats import IngestStats, NodeStats
from backend.ingest.timing import TimingParams
from backend.ingest.udp_source import DEFAULT_UDP_PORT, UdpSource

__all__ = [
    "Ingest",
    "IngestParams",
    "TimingParams",
    "IngestStats",
    "NodeStats",
    "SampleBatch",
    "RawPacket",
    "RAW_UDP",
    "RAW_CAN",
    "RAW_CAN_FD",
    "RAW_SLIMEVR",
    "SlimeVRSource",
    "DEFAULT_SLIMEVR_PORT",
    "UdpSource",
    "CanSource",
    "parse_can_spec",
    "ReplaySource",
    "replay_into",
    "RawWriter",
    "read_raw",
    "DEFAULT_UDP_PORT",
]
