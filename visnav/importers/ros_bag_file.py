"""Opening a ROS 1 bag (`.bag`) or a ROS 2 bag (the folder with `metadata.yaml` and its `.db3` or `.mcap`) with
the `rosbags` library, and the times of its messages.

`rosbags`' AnyReader registers every message type whose definition the bag stores (ROS 1 bags always store
them, in each connection's msgdef; ROS 2 bags from Iron on, and MCAP files): driver types such as the Water
Linked DVL message are read from the bag itself (`rosbags.typesys.get_types_from_msg`). A ROS 2 bag without
stored definitions is read with the standard types of ROS 2 Humble.
"""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

from visnav.importers.dive_writer import LogImportError

UNIX_STAMP_NS = 10 ** 17       # a header stamp before 1973 is not a Unix time (unset, or simulated time)


def bag_path(path: Path) -> Path:
    """What rosbags opens: a `.bag` file, or a ROS 2 bag's folder (also when given one of its storage files)."""
    if path.is_dir() or path.suffix == ".bag":
        return path
    if path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    if path.name == "metadata.yaml":
        return path.parent
    raise LogImportError(f"{path}: not a ROS bag: expected a ROS 1 .bag file or a ROS 2 bag's folder (with "
                         "metadata.yaml and its .db3 or .mcap)")


@contextmanager
def open_bag(path: Path):
    """An open `rosbags.highlevel.AnyReader` on the bag at `path`; LogImportError naming it when unreadable."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    where = bag_path(path)
    if not where.exists():
        raise LogImportError(f"{path}: no such bag")
    reader = AnyReader([where], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
    try:
        reader.open()
    except (AnyReaderError, OSError, ValueError) as e:
        raise LogImportError(f"{path}: not a readable ROS bag: {e}") from None
    try:
        yield reader
    finally:
        reader.close()


def deserialize(reader, raw: bytes, connection):
    """The message of one record; LogImportError naming the topic when its type cannot be decoded."""
    try:
        return reader.deserialize(raw, connection.msgtype)
    except Exception as e:             # rosbags raises several kinds (missing type, short buffer)
        raise LogImportError(f"{connection.topic}: cannot decode a {connection.msgtype} message: {e}") from None


def stamp_ns(msg, receive_ns: int) -> tuple[int, bool]:
    """(time ns, from the header): the message's header stamp when it has one that is a Unix time, else the bag's
    receive time."""
    header = getattr(msg, "header", None)
    if header is not None:
        t = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
        if t > UNIX_STAMP_NS:
            return t, True
    return int(receive_ns), False
