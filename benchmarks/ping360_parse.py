"""Our Ping protocol parser against the vendor's (bluerobotics-ping's PingParser), in the same run.

usage: python benchmarks/ping360_parse.py [--json FILE] [--messages N] [--repeats N]
Streams: the messages of the real Ping360 log in ../shared/data (as the bytes a serial port would deliver)
and a synthetic stream of N device_data messages of 1200 samples. For each parser: messages/s (parse and
decode to scan-line fields, best of the repeats) and the ratio ours / vendor's. Then recovery: on a damaged
copy of the synthetic stream (flipped bytes, lying lengths, garbage), how many intact messages each recovers.
"""
from __future__ import annotations

import argparse
import platform
import struct
import sys
import time
from pathlib import Path

import numpy as np
from brping.pingmessage import PingParser

from stereo_rig.core.jsonio import write_json
from visnav.sonar.protocol import (DEVICE_DATA, StreamParser, decode_device_data, encode_device_data,
                                   parse_bytes)
from visnav.sonar.viewer_log import read_viewer_log

ROOT = Path(__file__).resolve().parents[1]
REAL_LOG = ROOT.parent / "shared" / "data" / "sonar" / "ping360_viewer_log" / "ping360_sector.bin"
CHUNK = 4096                     # bytes per read, as from a serial port


def synthetic_stream(n_messages: int, seed: int = 0) -> tuple[bytes, list[int]]:
    """`n_messages` device_data frames (1200 samples each) back to back, and their offsets."""
    rng = np.random.default_rng(seed)
    frames = [encode_device_data(k % 400, rng.integers(0, 256, 1200, dtype=np.uint8)) for k in range(n_messages)]
    return b"".join(frames), list(np.cumsum([0] + [len(f) for f in frames])[:-1])


def ours(stream: bytes) -> list[int]:
    """Angles of the scan lines, parsed by visnav.sonar.protocol."""
    parser, angles = StreamParser(), []
    for i in range(0, len(stream), CHUNK):
        angles += [decode_device_data(f).angle_grad for f in parser.feed(stream[i:i + CHUNK])]
    return angles + [decode_device_data(f).angle_grad for f in parser.finish()]


def vendor(stream: bytes) -> list[int]:
    """Angles of the scan lines, parsed byte by byte by brping's PingParser (it decodes the fields too)."""
    parser, angles = PingParser(), []
    for byte in stream:
        if parser.parse_byte(byte) == PingParser.NEW_MESSAGE and parser.rx_msg.message_id == DEVICE_DATA:
            angles.append(parser.rx_msg.angle)
    return angles


def vendor_offsets(stream: bytes) -> list[int]:
    """Start offsets of the messages brping's parser returns (from their end and length)."""
    parser, out = PingParser(), []
    for i, byte in enumerate(stream):
        if parser.parse_byte(byte) == PingParser.NEW_MESSAGE:
            out.append(i + 1 - len(parser.rx_msg.msg_data))
    return out


def rate(parse, stream: bytes, repeats: int) -> tuple[float, int]:
    """Best messages/s of `parse` over `stream`, and the number of messages it found."""
    best, found = float("inf"), 0
    for _ in range(repeats):
        start = time.perf_counter()
        found = len(parse(stream))
        best = min(best, time.perf_counter() - start)
    return found / best, found


def damaged(stream: bytes, offsets: list[int], seed: int = 1) -> tuple[bytes, set[int]]:
    """`stream` with 2 % of its messages damaged (a flipped data byte, a lying length, or 20 garbage bytes
    written over the start of the next message's header), and the offsets of the intact messages."""
    rng = np.random.default_rng(seed)
    data, bad = bytearray(stream), set()
    for k in rng.choice(len(offsets) - 1, max(3, len(offsets) // 50), replace=False):
        o, kind = offsets[k], k % 3
        if kind == 0:
            data[o + 100] ^= 0xFF
        elif kind == 1:
            struct.pack_into("<H", data, o + 2, 1214 + 600)
        else:
            data[o:o + 20] = bytes(range(20))
        bad.add(o)
    return bytes(data), {o for o in offsets if o not in bad}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "ping360_parse.json"))
    parser.add_argument("--messages", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    streams = {}
    if REAL_LOG.is_file():
        streams["real_log"] = b"".join(r.frame.to_bytes() for r in read_viewer_log(REAL_LOG)[1])
    else:
        print(f"no real log at {REAL_LOG}: synthetic stream only")
    streams["synthetic"], offsets = synthetic_stream(args.messages)
    doc = {"machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine()},
           "streams": {}}
    for name, stream in streams.items():
        ours_rate, ours_n = rate(ours, stream, args.repeats)
        vendor_rate, vendor_n = rate(vendor, stream, args.repeats)
        doc["streams"][name] = {"bytes": len(stream), "messages_ours": ours_n, "messages_vendor": vendor_n,
                                "messages_per_s_ours": ours_rate, "messages_per_s_vendor": vendor_rate,
                                "ratio_ours_over_vendor": ours_rate / vendor_rate}
        print(f"{name:10s} {len(stream) / 1e6:6.2f} MB  ours {ours_rate:9.0f} msg/s  vendor {vendor_rate:8.0f} msg/s"
              f"  ratio {ours_rate / vendor_rate:5.1f}x  ({ours_n} / {vendor_n} messages)")
    bad_stream, intact = damaged(streams["synthetic"], offsets)
    frames, issues = parse_bytes(bad_stream)
    got_ours, got_vendor = {f.offset for f in frames} & intact, set(vendor_offsets(bad_stream)) & intact
    doc["recovery"] = {"messages": len(offsets), "intact": len(intact), "recovered_ours": len(got_ours),
                       "recovered_vendor": len(got_vendor), "issues_ours": len(issues)}
    print(f"damaged stream: {len(intact)} intact of {len(offsets)}; ours recovers {len(got_ours)} "
          f"(and locates {len(issues)} issues by byte offset), vendor {len(got_vendor)}")
    write_json(doc, args.json)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
