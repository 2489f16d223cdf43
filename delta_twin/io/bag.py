"""rosbag2 bags (Jazzy layout, MCAP storage) written and read without ROS.

A bag is a directory holding ``metadata.yaml`` and the ``.mcap`` files it lists. What
``BagWriter`` produces is what ``ros2 bag record`` on Jazzy produces: MCAP profile ``ros2``,
``ros2msg`` schemas with the full concatenated definition text, ``cdr`` messages, each channel
with its ``offered_qos_profiles``, and a version 9 ``metadata.yaml``; so ``ros2 bag info/play``,
Foxglove and the ``rosbags`` library all read it. No rclpy: the CLI and the tests run without
ROS, and the recorder/player nodes pass raw CDR bytes through ``write_raw``/``raw_messages``.

Nothing half-written ever appears under a bag's name: a bag is built in a sibling
``<name>.partial-*`` directory and renamed into place only once complete.
"""
from __future__ import annotations

import os
import shutil
import struct
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np
import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter
# mcap_ros2 has no public encoder API apart from its Writer, which cannot set channel metadata
# (the QoS profiles rosbag2 needs): use the functions its Writer uses (pinned version 0.6.0).
from mcap_ros2._dynamic import _for_each_msgdef, serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from delta_twin.core.errors import BagError
from delta_twin.io.msgdefs import MSGDEFS, TYPE_HASHES

METADATA_FILE = "metadata.yaml"
ROS_DISTRO = "jazzy"
BAG_VERSION = 9
_NS = 1_000_000_000
# RMW_DURATION_INFINITE as rosbag2 v9 writes it: what a publisher with default QoS offers
_INFINITE = {"sec": 9223372036, "nsec": 854775807}
# preset -> (history, depth, reliability, durability)
QOS_PRESETS = {
    "reliable": ("keep_last", 10, "reliable", "volatile"),
    "latched": ("keep_last", 1, "reliable", "transient_local"),
    "sensor": ("keep_last", 5, "best_effort", "volatile"),
}
# what a damaged file or message makes the mcap / CDR code raise
_READ_ERRORS = (McapError, struct.error, EOFError, ValueError, IndexError, KeyError,
                RuntimeError, NotImplementedError, OSError)


def _why(exc: BaseException) -> str:
    return str(exc) or type(exc).__name__


def ros_time(t_ns: int) -> dict:
    """builtin_interfaces Time/Duration fields for t_ns nanoseconds (nanosec always in [0, 1e9))."""
    sec, nanosec = divmod(int(t_ns), _NS)
    return {"sec": sec, "nanosec": nanosec}


def stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a decoded builtin_interfaces Time or Duration."""
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def qos_profile(preset: str) -> dict:
    """One offered QoS profile in rosbag2 v9 form (enum names in lower case, durations sec/nsec)."""
    if preset not in QOS_PRESETS:
        raise BagError(f"unknown qos preset '{preset}' (known: {', '.join(QOS_PRESETS)})")
    history, depth, reliability, durability = QOS_PRESETS[preset]
    return {
        "history": history,
        "depth": depth,
        "reliability": reliability,
        "durability": durability,
        "deadline": dict(_INFINITE),
        "lifespan": dict(_INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(_INFINITE),
        "avoid_ros_namespace_conventions": False,
    }


class _Dumper(yaml.SafeDumper):
    """Block YAML with list items indented under their key, the way rosbag2 (yaml-cpp) writes."""

    def increase_indent(self, flow=False, indentless=False):
        return super().increase_indent(flow, False)


def _dump_yaml(data: Any) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True)


def _field_table(msgtype: str, text: str) -> dict:
    """{'pkg/Type': {field: (nested 'pkg/Type' or None, is_array)}} for msgtype and its deps."""
    table: dict = {}

    def add(_full_name, short_name, spec):
        table[short_name] = {
            f.name: (None if f.type.is_primitive_type() else f"{f.type.pkg_name}/{f.type.type}",
                     f.type.is_array)
            for f in spec.fields
        }

    _for_each_msgdef(msgtype, text, add)
    return table


def _short(msgtype: str) -> str:
    parts = msgtype.split("/")
    return f"{parts[0]}/{parts[-1]}"


def _plain(value: Any, spec: str | None, table: dict, where: str) -> Any:
    """A copy of value the CDR encoder accepts (lists, Python scalars), unknown fields refused.

    The encoder silently writes defaults for misspelt or missing keys and rejects numpy arrays
    and tuples; a typo must not become a bag of zeros.
    """
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping) and spec is not None:
        fields = table[spec]
        unknown = sorted(set(value) - set(fields))
        if unknown:
            raise BagError(f"{where}: {spec} has no field {', '.join(map(repr, unknown))} "
                           f"(fields: {', '.join(fields)})")
        out = {}
        for name, item in value.items():
            nested, is_array = fields[name]
            if is_array and isinstance(item, (list, tuple)):
                out[name] = [_plain(x, nested, table, f"{where}.{name}[{i}]")
                             for i, x in enumerate(item)]
            else:
                out[name] = _plain(item, nested, table, f"{where}.{name}")
        return out
    if isinstance(value, (list, tuple)):
        return [_plain(x, spec, table, where) for x in value]
    return value


@dataclass
class _Topic:
    msgtype: str
    qos: list
    type_hash: str
    channel_id: int
    encode: Any
    fields: dict
    count: int = 0


class BagWriter:
    """Writes one rosbag2 bag directory at ``path`` (a single ``<name>_0.mcap``).

    Use as a context manager (or call open/close, abort on failure): the bag appears under
    ``path`` only on a clean exit; an exception removes everything written. An existing ``path``
    is refused unless overwrite=True, and then replaced only once the new bag is complete.
    """

    def __init__(self, path: str | os.PathLike, *, overwrite: bool = False):
        self.path = Path(path)
        self.overwrite = overwrite
        self._file_name = f"{self.path.name}_0.mcap"
        self._partial: Path | None = None
        self._stream = None
        self._mcap: McapWriter | None = None
        self._reset()

    def _reset(self) -> None:
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._t_min: int | None = None
        self._t_max: int | None = None

    # -- life cycle -------------------------------------------------------------------------
    def open(self) -> "BagWriter":
        """Start the bag in a fresh partial directory beside path."""
        if self._mcap is not None:
            raise BagError(f"{self.path}: bag writer is open already")
        self._check_target()
        self._reset()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._partial = self.path.with_name(f"{self.path.name}.partial-{uuid.uuid4().hex[:8]}")
            self._partial.mkdir()
            self._stream = open(self._partial / self._file_name, "wb")
            self._mcap = McapWriter(self._stream, compression=CompressionType.ZSTD)
            self._mcap.start(profile=Profile.ROS2, library=f"{LIBRARY_IDENTIFIER} delta_twin")
        except OSError as exc:
            self.abort()
            raise BagError(f"{self.path}: cannot start bag: {exc}") from exc
        return self

    def close(self) -> Path:
        """Finish the .mcap, write metadata.yaml and move the bag into place; returns path."""
        mcap = self._require_open()
        try:
            info = self._bag_info()
            mcap.add_metadata("rosbag2", {"serialized_metadata": _dump_yaml(info),
                                          "ROS_DISTRO": ROS_DISTRO})
            mcap.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
            self._stream.close()
            meta = self._partial / METADATA_FILE
            with open(meta, "w", encoding="utf-8") as f:
                f.write(_dump_yaml({"rosbag2_bagfile_information": info}))
                f.flush()
                os.fsync(f.fileno())
            self._commit()
        except BaseException as exc:
            self.abort()
            if isinstance(exc, OSError):
                raise BagError(f"{self.path}: cannot finish bag: {exc}") from exc
            raise
        self._mcap = self._partial = self._stream = None
        return self.path

    def abort(self) -> None:
        """Drop everything written so far; the final path is left as it was."""
        if self._stream is not None:
            try:
                self._stream.close()
            except OSError:
                pass
        if self._partial is not None:
            shutil.rmtree(self._partial, ignore_errors=True)
        self._mcap = self._partial = self._stream = None

    def __enter__(self) -> "BagWriter":
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None:
            self.abort()
        elif self._mcap is not None:
            self.close()
        return False

    # -- content ----------------------------------------------------------------------------
    def add_topic(self, name: str, msgtype: str, qos: str = "reliable", *,
                  msgdef: str | None = None, type_hash: str | None = None) -> None:
        """Declare a topic: msgtype like 'sensor_msgs/msg/JointState', qos a QOS_PRESETS key.

        Types outside delta_twin.io.msgdefs need msgdef, their full ros2msg definition text.
        """
        mcap = self._require_open()
        if name in self._topics:
            raise BagError(f"{self.path}: topic {name} added twice")
        text = MSGDEFS.get(msgtype) if msgdef is None else msgdef
        if text is None:
            raise BagError(f"{self.path}: no message definition for {msgtype} (topic {name}); "
                           f"known: {', '.join(MSGDEFS)}, or pass msgdef=")
        profiles = [qos_profile(qos)]
        try:
            encoders = serialize_dynamic(msgtype, text)
            fields = _field_table(msgtype, text)
        except Exception as exc:  # the vendored rosidl parser raises many kinds
            raise BagError(f"{self.path}: cannot parse the definition of {msgtype}: "
                           f"{exc}") from exc
        if msgtype not in self._schemas:
            self._schemas[msgtype] = mcap.register_schema(msgtype, SchemaEncoding.ROS2,
                                                          text.encode())
        channel_id = mcap.register_channel(
            topic=name, message_encoding=MessageEncoding.CDR, schema_id=self._schemas[msgtype],
            metadata={"offered_qos_profiles": _dump_yaml(profiles).rstrip("\n")})
        if type_hash is None:
            type_hash = TYPE_HASHES.get(msgtype, "")
        self._topics[name] = _Topic(msgtype, profiles, type_hash, channel_id, encoders[msgtype],
                                    fields)

    def write(self, topic: str, t_ns: int, msg: Mapping) -> None:
        """Serialise a plain nested dict (field names as in the .msg) and log it at t_ns."""
        entry = self._topic(topic)
        where = f"{self.path}: {topic} at t = {t_ns} ns"
        try:
            data = entry.encode(_plain(msg, _short(entry.msgtype), entry.fields, where))
        except BagError:
            raise
        except Exception as exc:  # wrong value types surface as ValueError/TypeError/struct.error
            raise BagError(f"{where}: cannot serialise {entry.msgtype}: {exc}") from exc
        self._add(entry, t_ns, data)

    def write_raw(self, topic: str, t_ns: int, cdr: bytes) -> None:
        """Log already serialised CDR bytes (e.g. from an rclpy raw subscription) at t_ns."""
        if not isinstance(cdr, (bytes, bytearray, memoryview)):
            raise BagError(f"{self.path}: {topic} at t = {t_ns} ns: write_raw needs bytes, "
                           f"got {type(cdr).__name__}")
        self._add(self._topic(topic), t_ns, bytes(cdr))

    # -- internals --------------------------------------------------------------------------
    def _require_open(self) -> McapWriter:
        if self._mcap is None:
            raise BagError(f"{self.path}: bag writer is not open (use it in a with block)")
        return self._mcap

    def _topic(self, topic: str) -> _Topic:
        self._require_open()
        try:
            return self._topics[topic]
        except KeyError:
            raise BagError(f"{self.path}: topic {topic} was not added (add_topic first)") from None

    def _add(self, entry: _Topic, t_ns: int, data: bytes) -> None:
        t = int(t_ns)
        if not 0 <= t < 2**63:
            raise BagError(f"{self.path}: {entry.msgtype} message at t = {t} ns: log time must be "
                           "non-negative nanoseconds")
        self._mcap.add_message(channel_id=entry.channel_id, log_time=t, publish_time=t, data=data)
        entry.count += 1
        self._t_min = t if self._t_min is None else min(self._t_min, t)
        self._t_max = t if self._t_max is None else max(self._t_max, t)

    def _bag_info(self) -> dict:
        """The rosbag2_bagfile_information mapping, keys in the order rosbag2 writes them."""
        start = self._t_min or 0
        duration = 0 if self._t_min is None else self._t_max - self._t_min
        count = sum(t.count for t in self._topics.values())
        return {
            "version": BAG_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": name,
                        "type": t.msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": t.qos,
                        "type_description_hash": t.type_hash,
                    },
                    "message_count": t.count,
                }
                for name, t in self._topics.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self._file_name],
            "files": [{
                "path": self._file_name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": count,
            }],
            "custom_data": {},
            "ros_distro": ROS_DISTRO,
        }

    def _check_target(self) -> None:
        """Refuse to write over anything but (with overwrite) an earlier bag or an empty folder."""
        if not (self.path.exists() or self.path.is_symlink()):
            return
        if not self.overwrite:
            raise BagError(f"{self.path} exists already, not overwriting.")
        is_bag = self.path.is_dir() and (self.path / METADATA_FILE).is_file()
        if not is_bag and not (self.path.is_dir() and not any(self.path.iterdir())):
            raise BagError(f"{self.path} exists and is not a rosbag2 bag; not replacing it.")

    def _commit(self) -> None:
        """Rename the finished partial directory to path, replacing an old bag only now."""
        self._check_target()
        if not self.path.exists():
            os.rename(self._partial, self.path)
            return
        old = self.path.with_name(f"{self.path.name}.old-{uuid.uuid4().hex[:8]}")
        os.rename(self.path, old)
        try:
            os.rename(self._partial, self.path)
        except BaseException:
            os.rename(old, self.path)
            raise
        shutil.rmtree(old, ignore_errors=True)


class BagReader:
    """Reads a rosbag2 bag directory with MCAP storage (any writer: rosbag2, rosbags, ours).

    The constructor checks the layout (metadata.yaml, the listed .mcap files, their MCAP
    header and summary), so a bad path fails at once with a BagError saying what is wrong.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._factories: dict[Path, DecoderFactory] = {}
        info = self._load_info()
        try:
            names = [str(x) for x in info["relative_file_paths"]]
            self._topics = {
                str(t["topic_metadata"]["name"]): (str(t["topic_metadata"]["type"]),
                                                   int(t["message_count"]))
                for t in info.get("topics_with_message_count") or []
            }
            self.message_count = int(info.get("message_count", 0))
            self.starting_time_ns = int(info["starting_time"]["nanoseconds_since_epoch"])
            self.duration_ns = int(info["duration"]["nanoseconds"])
        except (KeyError, TypeError, ValueError) as exc:
            raise BagError(f"{self.path} is not a rosbag2 bag: metadata.yaml lacks or garbles "
                           f"{exc}") from None
        storage = info.get("storage_identifier")
        if storage != "mcap":
            raise BagError(f"{self.path}: storage '{storage}' is not supported (only mcap)")
        if info.get("compression_mode"):
            raise BagError(f"{self.path}: compressed bags (compression_mode "
                           f"'{info['compression_mode']}') are not supported")
        self.files = [self.path / Path(n).name for n in names]
        missing = [f.name for f in self.files if not f.is_file()]
        if missing:
            raise BagError(f"{self.path} is not a complete rosbag2 bag: missing "
                           f"{', '.join(missing)}")
        for file in self.files:
            self._check_file(file)

    def topics(self) -> dict[str, tuple[str, int]]:
        """{topic: (message type, message count)} as metadata.yaml lists them."""
        return dict(self._topics)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, Any]]:
        """(topic, log time [ns], decoded message) in log-time order; fields as attributes."""
        for file, schema, channel, message in self._records(topics):
            decoder = self._decoder(file, schema, channel)
            try:
                msg = decoder(message.data)
            except _READ_ERRORS as exc:
                raise BagError(f"{self.path}: cannot decode {channel.topic} message at "
                               f"t = {message.log_time} ns in {file.name}: {exc}") from exc
            yield channel.topic, message.log_time, msg

    def raw_messages(self, topics: Iterable[str] | None = None
                     ) -> Iterator[tuple[str, str, int, bytes]]:
        """(topic, message type, log time [ns], CDR bytes) in log-time order, for replay."""
        for _file, schema, channel, message in self._records(topics):
            msgtype = schema.name if schema is not None else self._topics.get(
                channel.topic, ("", 0))[0]
            yield channel.topic, msgtype, message.log_time, bytes(message.data)

    # -- internals --------------------------------------------------------------------------
    def _load_info(self) -> dict:
        if not self.path.exists():
            raise BagError(f"{self.path} is not a rosbag2 bag: it does not exist")
        if not self.path.is_dir():
            raise BagError(f"{self.path} is not a rosbag2 bag: not a directory")
        meta = self.path / METADATA_FILE
        if not meta.is_file():
            raise BagError(f"{self.path} is not a rosbag2 bag: no {METADATA_FILE}")
        try:
            doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            raise BagError(f"{self.path} is not a rosbag2 bag: unreadable {METADATA_FILE}: "
                           f"{exc}") from None
        info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
        if not isinstance(info, dict):
            raise BagError(f"{self.path} is not a rosbag2 bag: {METADATA_FILE} has no "
                           "rosbag2_bagfile_information")
        return info

    def _check_file(self, file: Path) -> None:
        if file.stat().st_size == 0:
            raise BagError(f"{self.path}: {file.name} is empty (recording never finished?)")
        try:
            with open(file, "rb") as f:
                reader = make_reader(f, validate_crcs=True)
                reader.get_header()
                reader.get_summary()
        except _READ_ERRORS as exc:
            raise BagError(f"{self.path}: {file.name} is not a readable MCAP file (corrupt or "
                           f"truncated): {_why(exc)}") from None

    def _records(self, topics: Iterable[str] | None):
        wanted = None if topics is None else list(topics)
        for file in self.files:
            try:
                with open(file, "rb") as f:
                    reader = make_reader(f, validate_crcs=True)
                    for schema, channel, message in reader.iter_messages(
                            topics=wanted, log_time_order=True):
                        yield file, schema, channel, message
            except _READ_ERRORS as exc:
                raise BagError(f"{self.path}: {file.name} cannot be read (corrupt or truncated): "
                               f"{_why(exc)}") from None

    def _decoder(self, file: Path, schema, channel):
        factory = self._factories.setdefault(file, DecoderFactory())
        try:
            decoder = factory.decoder_for(channel.message_encoding, schema)
        except _READ_ERRORS as exc:
            raise BagError(f"{self.path}: cannot parse the schema of {channel.topic} in "
                           f"{file.name}: {exc}") from exc
        if decoder is None:
            raise BagError(f"{self.path}: {channel.topic} in {file.name} has no decodable schema "
                           f"(encoding '{channel.message_encoding}', schema "
                           f"'{getattr(schema, 'encoding', None)}'; only cdr with ros2msg)")
        return decoder
