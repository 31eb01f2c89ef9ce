"""What rosbag2 (ROS 2 Jazzy, metadata version 9, MCAP storage) writes, as plain Python.

Contract
--------
No rclpy import: everything here works on plain values, so the writer and reader stay
usable without a ROS install (the nodes convert rclpy objects with :func:`qos_to_dict`,
which only reads attributes).

* Errors: :class:`BagError` is the one base class of every error the bag layer raises or
  reports; each subclass names the file, the byte offset and/or the topic it is about.
* QoS: a profile is a dict in Jazzy's v9 form (``history: keep_last``, ``depth``,
  ``reliability: reliable``, ``durability: transient_local``, ``deadline: {sec, nsec}``,
  ``lifespan``, ``liveliness``, ``liveliness_lease_duration``,
  ``avoid_ros_namespace_conventions``). Policy names are the strings of
  ``rmw_qos_*_policy_to_str`` (``"unknown"`` where rmw has none), durations are
  ``{sec, nsec}`` with rmw's infinity ``{9223372036, 854775807}``.
  :func:`qos_profiles_to_yaml` renders a list the way rosbag2's
  ``serialize_rclcpp_qos_vector`` (yaml-cpp ``YAML::Dump``) does; that string is the MCAP
  channel metadata ``offered_qos_profiles``. In metadata.yaml v9 the same list is a YAML
  sequence, not a string.
* Schema text (:func:`message_definition`): what rosbag2_cpp's
  ``LocalMessageDefinitionSource`` stores for encoding ``ros2msg``: the root type's
  ``.msg`` file verbatim (rosbag2 does *not* strip comments), then for each dependency not
  yet emitted, depth first, dependencies of one file in sorted order: ``"\\n"``, a line of
  80 ``=``, ``"MSG: pkg/Type"`` (the name as written in the .msg field, package added when
  missing) and that file's text. Files are found like ``ament_index_cpp`` does
  (``<prefix>/share/ament_index/resource_index/packages/<pkg>`` over ``AMENT_PREFIX_PATH``,
  then ``<prefix>/share/<pkg>/msg/<Type>.msg``), with fall-backs (next to the importable
  Python package, extra directories). Only ``wstring`` differs on purpose: rosbag2 would
  look for a type named ``wstring``, we treat it as the primitive it is.
* metadata.yaml (:func:`bag_metadata`, :func:`write_metadata`, :func:`read_metadata`):
  ``rosbag2_bagfile_information`` version 9 with ``storage_identifier: mcap``, durations
  and times in integer nanoseconds, ``files`` and ``relative_file_paths`` holding file
  *names* relative to the bag directory. Written atomically (temp file + rename).
  Reading refuses a file name that would leave the bag directory.
* Type names: ``pkg/msg/Type`` everywhere in the bag (schema name, metadata type).
"""
from __future__ import annotations

import importlib
import importlib.util
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import yaml

__all__ = [
    "BagError", "BagNotFoundError", "BagEmptyError", "BagFormatError", "BagTruncatedError",
    "BagCorruptError", "UnknownSchemaError", "SchemaNotFoundError", "MetadataError",
    "BagWriteError",
    "METADATA_VERSION", "METADATA_FILE", "STORAGE_ID", "PROFILE", "SCHEMA_ENCODING",
    "MESSAGE_ENCODING", "DEFAULT_ROS_DISTRO", "RMW_DURATION_INFINITE_NS",
    "qos_dict", "qos_to_dict", "qos_profiles_to_yaml", "qos_profiles_from_yaml",
    "normalize_qos_dict", "split_type_name", "normalize_type_name", "find_msg_file",
    "message_definition", "definition_from_class", "type_hash_from_share", "bag_metadata",
    "write_metadata", "read_metadata", "safe_file_name",
]

METADATA_VERSION = 9
METADATA_FILE = "metadata.yaml"
STORAGE_ID = "mcap"
PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
DEFAULT_ROS_DISTRO = "jazzy"
RMW_DURATION_INFINITE_NS = 2**63 - 1     # rmw's RMW_DURATION_INFINITE, {9223372036, 854775807}


# --------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------
class BagError(Exception):
    """Base of every bag-layer error. ``path``, ``offset`` (bytes) and ``topic`` may be None."""

    def __init__(self, message: str, *, path: str | os.PathLike | None = None,
                 offset: int | None = None, topic: str | None = None):
        self.path = None if path is None else str(path)
        self.offset = offset
        self.topic = topic
        where = []
        if self.path is not None:
            where.append(self.path)
        if offset is not None:
            where.append(f"offset {offset}")
        if topic is not None:
            where.append(f"topic {topic!r}")
        self.detail = message
        super().__init__(f"{message} ({', '.join(where)})" if where else message)


class BagNotFoundError(BagError):
    """The bag path does not exist, or a bag directory holds no .mcap file."""


class BagEmptyError(BagError):
    """The file has no bytes (or fewer than the 8-byte MCAP magic)."""


class BagFormatError(BagError):
    """Not an MCAP file (bad magic / header), or not the ros2 profile."""


class BagTruncatedError(BagError):
    """The file ends inside a record or before its footer (writer killed, copy cut short)."""


class BagCorruptError(BagError):
    """A record fails its CRC, does not decompress, or its fields contradict its length."""


class UnknownSchemaError(BagError):
    """A channel whose schema is missing, not ros2msg/ros2idl, or whose type cannot be used."""


class SchemaNotFoundError(BagError):
    """No .msg definition could be found (or generated) for a type while writing."""


class MetadataError(BagError):
    """metadata.yaml is missing a field, has a bad value, or points outside the bag."""


class BagWriteError(BagError):
    """The writer cannot write: bad output directory, bad arguments, I/O failure, closed."""


# --------------------------------------------------------------------------------------------
# QoS
# --------------------------------------------------------------------------------------------
# Names from rmw_qos_*_policy_to_str (rmw/qos_string_conversions.h); None there -> "unknown".
_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown",
                4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown",
               4: "best_available"}
_LIVELINESS = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown",
               5: "best_available"}
_POLICIES = {"history": _HISTORY, "reliability": _RELIABILITY, "durability": _DURABILITY,
             "liveliness": _LIVELINESS}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")
_QOS_KEYS = ("history", "depth", "reliability", "durability", "deadline", "lifespan",
             "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions")


def _duration(ns: int) -> dict:
    ns = int(ns)
    if ns < 0 or ns >= RMW_DURATION_INFINITE_NS:
        ns = RMW_DURATION_INFINITE_NS
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _policy_name(kind: str, value: Any) -> str:
    table = _POLICIES[kind]
    if isinstance(value, str):
        name = value.strip().lower()
        if name not in table.values():
            raise ValueError(f"unknown {kind} policy {value!r}; expected one of "
                             f"{sorted(set(table.values()))}")
        return name
    value = int(getattr(value, "value", value))
    # rmw's liveliness 2 (manual_by_node) is deprecated and has no string: "unknown".
    return table.get(value, "unknown")


def qos_dict(*, history: Any = "keep_last", depth: int = 10, reliability: Any = "reliable",
             durability: Any = "volatile", deadline_ns: int = RMW_DURATION_INFINITE_NS,
             lifespan_ns: int = RMW_DURATION_INFINITE_NS, liveliness: Any = "automatic",
             liveliness_lease_duration_ns: int = RMW_DURATION_INFINITE_NS,
             avoid_ros_namespace_conventions: bool = False) -> dict:
    """A v9 QoS dict from names or rmw enum values; durations in ns (>= 2**63-1: infinite)."""
    return {
        "history": _policy_name("history", history),
        "depth": int(depth),
        "reliability": _policy_name("reliability", reliability),
        "durability": _policy_name("durability", durability),
        "deadline": _duration(deadline_ns),
        "lifespan": _duration(lifespan_ns),
        "liveliness": _policy_name("liveliness", liveliness),
        "liveliness_lease_duration": _duration(liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


def qos_to_dict(profile: Any) -> dict:
    """v9 dict of an rclpy ``QoSProfile`` (attributes read duck-typed; no rclpy import).

    A profile from ``get_publishers_info_by_topic`` has ``history: unknown, depth: 0``
    because DDS discovery does not carry them: that is also what rosbag2 records.
    """
    def ns(d: Any) -> int:
        return int(getattr(d, "nanoseconds", d))
    return qos_dict(history=profile.history, depth=profile.depth,
                    reliability=profile.reliability, durability=profile.durability,
                    deadline_ns=ns(profile.deadline), lifespan_ns=ns(profile.lifespan),
                    liveliness=profile.liveliness,
                    liveliness_lease_duration_ns=ns(profile.liveliness_lease_duration),
                    avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def normalize_qos_dict(d: Mapping) -> dict:
    """Validate a v9 (names) or v8 (integers) QoS mapping; return the v9 dict."""
    if not isinstance(d, Mapping):
        raise ValueError(f"QoS profile must be a mapping, got {type(d).__name__}")
    missing = [k for k in _QOS_KEYS if k not in d]
    if missing:
        raise ValueError(f"QoS profile lacks {missing}")
    out = {}
    for key in _QOS_KEYS:
        v = d[key]
        if key in _POLICIES:
            out[key] = _policy_name(key, v)
        elif key in _DURATIONS:
            if not isinstance(v, Mapping) or "sec" not in v or "nsec" not in v:
                raise ValueError(f"QoS {key} must be {{sec, nsec}}, got {v!r}")
            out[key] = {"sec": int(v["sec"]), "nsec": int(v["nsec"])}
        elif key == "depth":
            out[key] = int(v)
        else:
            out[key] = bool(v)
    return out


def qos_profiles_to_yaml(profiles: Iterable[Mapping]) -> str:
    """The MCAP ``offered_qos_profiles`` string, as yaml-cpp's ``YAML::Dump`` writes it."""
    profiles = [normalize_qos_dict(p) for p in profiles]
    if not profiles:
        return "[]"
    lines: list[str] = []
    for p in profiles:
        first = True
        for key in _QOS_KEYS:
            lead = "- " if first else "  "
            first = False
            v = p[key]
            if key in _DURATIONS:
                lines.append(f"{lead}{key}:")
                lines.append(f"    sec: {v['sec']}")
                lines.append(f"    nsec: {v['nsec']}")
            elif isinstance(v, bool):
                lines.append(f"{lead}{key}: {'true' if v else 'false'}")
            else:
                lines.append(f"{lead}{key}: {v}")
    return "\n".join(lines)


def qos_profiles_from_yaml(text: str | None) -> list[dict]:
    """Parse an ``offered_qos_profiles`` string (v9 names or v8 integers; '' -> [])."""
    if text is None or not str(text).strip():
        return []
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"offered_qos_profiles is not YAML: {exc}") from None
    if data is None:
        return []
    if not isinstance(data, list):
        raise ValueError("offered_qos_profiles must be a YAML sequence")
    return [normalize_qos_dict(x) for x in data]


# --------------------------------------------------------------------------------------------
# type names and message definitions
# --------------------------------------------------------------------------------------------
_NAME = r"[A-Za-z][A-Za-z0-9_]*"
_TYPE_RE = re.compile(rf"^({_NAME})/(?:({_NAME})/)?({_NAME})$")
# rosbag2's field-type pattern: a token at a line start, optional [..], then whitespace.
_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8",
                         "int16", "uint16", "int32", "uint32", "int64", "uint64", "string",
                         "wstring"})
SEPARATOR = "=" * 80


def split_type_name(name: str) -> tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, 'msg', Type); ValueError otherwise."""
    m = _TYPE_RE.match(name or "")
    if not m:
        raise ValueError(f"not a ROS type name: {name!r} (expected pkg/msg/Type)")
    return m.group(1), m.group(2) or "msg", m.group(3)


def normalize_type_name(name: str) -> str:
    pkg, ns, typ = split_type_name(name)
    return f"{pkg}/{ns}/{typ}"


def _share_dirs(pkg: str, extra_dirs: Sequence[str | os.PathLike] = ()) -> list[Path]:
    """Candidate share directories of ``pkg``, ament index first."""
    out: list[Path] = []
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        marker = Path(prefix, "share", "ament_index", "resource_index", "packages", pkg)
        if marker.is_file():
            out.append(Path(prefix, "share", pkg))
    try:
        spec = importlib.util.find_spec(pkg)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        for loc in spec.submodule_search_locations:
            # <prefix>/lib/pythonX.Y/site-packages/<pkg> -> <prefix>/share/<pkg>
            p = Path(loc).resolve()
            if len(p.parents) >= 4:
                out.append(p.parents[3] / "share" / pkg)
    for d in extra_dirs:
        out += [Path(d, pkg), Path(d, "share", pkg), Path(d)]
    seen, uniq = set(), []
    for p in out:
        if p not in seen:
            seen.add(p)
            uniq.append(p)
    return uniq


def find_msg_file(type_name: str, extra_dirs: Sequence[str | os.PathLike] = ()) -> Path | None:
    """Path of ``<share>/<ns>/<Type>.msg`` for ``pkg/[ns/]Type``, or None.

    For an ``extra_dirs`` entry ``D`` it also tries ``D/<pkg>/<ns>/``, ``D/share/<pkg>/<ns>/``
    and ``D/<ns>/`` (a package source tree such as ``msg_defs``), the last only when
    ``D/package.xml`` names ``pkg``.
    """
    pkg, ns, typ = split_type_name(type_name)
    for share in _share_dirs(pkg, extra_dirs):
        f = share / ns / f"{typ}.msg"
        if f.is_file():
            if share in [Path(d) for d in extra_dirs]:
                xml = share / "package.xml"
                if not (xml.is_file() and f"<name>{pkg}</name>" in xml.read_text(errors="replace")):
                    continue
            return f
    return None


def _dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for m in _FIELD_TYPE_RE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


_IDL_TO_MSG = {"boolean": "bool", "octet": "byte", "float": "float32", "double": "float64",
               "char": "char", "int8": "int8", "uint8": "uint8", "int16": "int16",
               "uint16": "uint16", "int32": "int32", "uint32": "uint32", "int64": "int64",
               "uint64": "uint64", "string": "string", "wstring": "wstring"}


def _idl_field_to_msg(t: str) -> str:
    """rclpy ``get_fields_and_field_types`` strings -> .msg field types."""
    m = re.fullmatch(r"sequence<(.+?)(?:,\s*(\d+))?>", t)
    if m:
        inner = _idl_field_to_msg(m.group(1))
        return f"{inner}[<={m.group(2)}]" if m.group(2) else f"{inner}[]"
    m = re.fullmatch(r"(.+)\[(\d+)\]", t)
    if m:
        return f"{_idl_field_to_msg(m.group(1))}[{m.group(2)}]"
    m = re.fullmatch(r"(w?string)<(\d+)>", t)
    if m:
        return f"{m.group(1)}<={m.group(2)}"
    return _IDL_TO_MSG.get(t, t)


def definition_from_class(cls: Any) -> str:
    """A .msg text generated from a generated Python message class (fields only).

    Fallback for types whose .msg file is not installed (e.g. generated from .idl); comments,
    constants and default values are not recoverable from the class.
    """
    fields = cls.get_fields_and_field_types()
    lines = ["# generated from the Python type support: no .msg file was found"]
    lines += [f"{_idl_field_to_msg(t)} {name}" for name, t in fields.items()]
    return "\n".join(lines) + "\n"


def _load_class(type_name: str):
    pkg, ns, typ = split_type_name(type_name)
    return getattr(importlib.import_module(f"{pkg}.{ns}"), typ)


def message_definition(type_name: str, extra_dirs: Sequence[str | os.PathLike] = (),
                       *, allow_generated: bool = True, max_depth: int = 50) -> str:
    """rosbag2's ``ros2msg`` schema text for ``type_name`` (see module docstring).

    Raises :class:`SchemaNotFoundError` when a definition (root or dependency) is found
    neither as a .msg file nor, with ``allow_generated``, via an importable Python class.
    """
    texts: dict[str, str] = {}

    def load(name: str) -> str:
        if name not in texts:
            f = find_msg_file(name, extra_dirs)
            if f is not None:
                texts[name] = f.read_text(encoding="utf-8")
            elif allow_generated:
                try:
                    texts[name] = definition_from_class(_load_class(name))
                except Exception as exc:  # ImportError, AttributeError, ValueError
                    raise SchemaNotFoundError(
                        f"no .msg definition for {name} (searched the ament index, the "
                        f"Python package's share dir and {list(map(str, extra_dirs))}) and "
                        f"the type cannot be imported: {exc}", topic=None) from None
            else:
                raise SchemaNotFoundError(f"no .msg definition for {name}")
        return texts[name]

    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise SchemaNotFoundError(f"dependency depth limit reached resolving {type_name}")
        text = load(name)
        out = text
        for dep in _dependencies(text, split_type_name(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += f"\n{SEPARATOR}\nMSG: {dep}\n" + append(dep, depth - 1)
        return out

    try:
        split_type_name(type_name)
    except ValueError as exc:
        raise SchemaNotFoundError(str(exc)) from None
    return append(type_name, max_depth)


def type_hash_from_share(type_name: str, extra_dirs: Sequence[str | os.PathLike] = ()) -> str:
    """The RIHS01 hash rosidl stored in ``share/<pkg>/msg/<Type>.json``, or '' if absent."""
    try:
        pkg, ns, typ = split_type_name(type_name)
    except ValueError:
        return ""
    full = f"{pkg}/{ns}/{typ}"
    for share in _share_dirs(pkg, extra_dirs):
        f = share / ns / f"{typ}.json"
        if f.is_file():
            try:
                for h in json.loads(f.read_text()).get("type_hashes", []):
                    if h.get("type_name") == full:
                        return str(h.get("hash_string", ""))
            except (OSError, ValueError, AttributeError):
                return ""
    return ""


# --------------------------------------------------------------------------------------------
# metadata.yaml
# --------------------------------------------------------------------------------------------
_SAFE_NAME_RE = re.compile(r"[^A-Za-z0-9._-]+")


def safe_file_name(stem: str, suffix: str = "") -> str:
    """A file name made only of ``[A-Za-z0-9._-]``, never '', '.', '..' or hidden."""
    s = _SAFE_NAME_RE.sub("_", str(stem)).strip(".") or "bag"
    return s[:200] + suffix


def bag_metadata(*, files: Sequence[Mapping], topics: Sequence[Mapping],
                 ros_distro: str = DEFAULT_ROS_DISTRO,
                 custom_data: Mapping[str, str] | None = None) -> dict:
    """The ``rosbag2_bagfile_information`` mapping (v9).

    ``files``: ``{path (file name), starting_time_ns, duration_ns, message_count}``;
    ``topics``: ``{name, type, serialization_format, offered_qos_profiles (list of dicts),
    type_description_hash, message_count}``. Bag totals are derived from ``files``.
    """
    counted = [f for f in files if f["message_count"]]
    if counted:
        start = min(int(f["starting_time_ns"]) for f in counted)
        end = max(int(f["starting_time_ns"]) + int(f["duration_ns"]) for f in counted)
    else:
        start = end = 0
    return {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_ID,
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(int(f["message_count"]) for f in files),
        "topics_with_message_count": [
            {"topic_metadata": {
                "name": t["name"],
                "type": t["type"],
                "serialization_format": t.get("serialization_format", MESSAGE_ENCODING),
                "offered_qos_profiles": [normalize_qos_dict(q)
                                         for q in t.get("offered_qos_profiles", [])],
                "type_description_hash": t.get("type_description_hash", ""),
            }, "message_count": int(t["message_count"])}
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f["path"] for f in files],
        "files": [{"path": f["path"],
                   "starting_time": {"nanoseconds_since_epoch": int(f["starting_time_ns"])},
                   "duration": {"nanoseconds": int(f["duration_ns"])},
                   "message_count": int(f["message_count"])} for f in files],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ros_distro,
    }


class _Dumper(yaml.SafeDumper):
    """Block style, sequences indented under their key (as yaml-cpp writes them)."""

    def increase_indent(self, flow=False, indentless=False):
        return super().increase_indent(flow, False)


def dump_yaml(data: Any) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=False, width=10_000)


def write_metadata(bag_dir: str | os.PathLike, info: Mapping) -> Path:
    """Atomically write ``bag_dir/metadata.yaml`` for an info mapping (see bag_metadata)."""
    bag_dir = Path(bag_dir)
    text = dump_yaml({"rosbag2_bagfile_information": dict(info)})
    fd, tmp = tempfile.mkstemp(prefix=".metadata.", suffix=".tmp", dir=bag_dir)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, bag_dir / METADATA_FILE)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return bag_dir / METADATA_FILE


def _require(d: Mapping, key: str, path: Path, kind: type | tuple = object) -> Any:
    if not isinstance(d, Mapping) or key not in d:
        raise MetadataError(f"metadata.yaml lacks {key!r}", path=path)
    v = d[key]
    if not isinstance(v, kind):
        raise MetadataError(f"metadata.yaml {key!r} has a bad value {v!r}", path=path)
    return v


def read_metadata(bag_dir: str | os.PathLike) -> dict:
    """Read and check ``bag_dir/metadata.yaml`` (versions 4..9); return the inner mapping.

    Offered QoS profiles come back as lists of v9 dicts whatever the version; file names
    are checked to stay inside ``bag_dir``. Raises :class:`MetadataError`.
    """
    bag_dir = Path(bag_dir)
    path = bag_dir / METADATA_FILE
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MetadataError("no metadata.yaml", path=path) from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise MetadataError(f"metadata.yaml unreadable: {exc}", path=path) from None
    info = _require(raw, "rosbag2_bagfile_information", path, Mapping)
    version = _require(info, "version", path, int)
    if not 4 <= version <= METADATA_VERSION:
        raise MetadataError(f"metadata.yaml version {version} not supported (4..9)", path=path)
    storage = _require(info, "storage_identifier", path, str)
    if storage != STORAGE_ID:
        raise MetadataError(f"storage {storage!r} is not {STORAGE_ID!r}", path=path)
    out = dict(info)
    names = _require(info, "relative_file_paths", path, list)
    for n in names:
        if not isinstance(n, str) or not n:
            raise MetadataError(f"bad file name {n!r} in relative_file_paths", path=path)
        p = Path(n)
        if p.is_absolute() or ".." in p.parts or len(p.parts) != 1:
            raise MetadataError(f"file name {n!r} would leave the bag directory", path=path)
    topics = []
    for t in _require(info, "topics_with_message_count", path, list):
        tm = _require(t, "topic_metadata", path, Mapping)
        q = tm.get("offered_qos_profiles", [])
        try:
            qos = qos_profiles_from_yaml(q) if isinstance(q, str) else \
                [normalize_qos_dict(x) for x in (q or [])]
        except ValueError as exc:
            raise MetadataError(f"bad offered_qos_profiles: {exc}", path=path,
                                topic=str(tm.get("name"))) from None
        topics.append({"name": _require(tm, "name", path, str),
                       "type": _require(tm, "type", path, str),
                       "serialization_format": _require(tm, "serialization_format", path, str),
                       "offered_qos_profiles": qos,
                       "type_description_hash": str(tm.get("type_description_hash", "") or ""),
                       "message_count": int(_require(t, "message_count", path, int))})
    out["topics_with_message_count"] = topics
    _require(_require(info, "duration", path, Mapping), "nanoseconds", path, int)
    _require(_require(info, "starting_time", path, Mapping), "nanoseconds_since_epoch", path, int)
    _require(info, "message_count", path, int)
    return out
