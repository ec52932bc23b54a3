"""Helpers of the ``imucap`` command-line tests."""

import socket

from backend.cli import main


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def fuse_rejects(tmp_path, capsys, text: str, *options: str) -> str:
    """Run ``imucap fuse`` (with ``options``) on a CSV file holding ``text``; check that it exits
    with status 2 and writes no output file; returns what it printed on stderr."""
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    src.write_text(text)
    assert main(["fuse", str(src), "-o", str(out), *options]) == 2
    err = capsys.readouterr().err
    assert not out.exists()
    return err
