"""Opening ROS 2 bags (sqlite3 / mcap, split, zstd-compressed) and streaming their messages.

`BagReader` sits on `rosbags.rosbag2.Reader`, opened on each *storage file* of the bag. A bag
directory's metadata.yaml is used for the file list, the storage id and the compression mode only;
messages, topics and counts come from the storage files themselves. That is the fallback of
REFERENCE.md section 3 made the normal path: when metadata.yaml's QoS text differs from the storage
file's, rosbags' directory reader silently yields zero messages, while reading the storage files
directly gives them all. Several storage files (a split bag) are merged in receive-time order.

Types: the definitions embedded in the bag (mcap schemas, sqlite3 `message_definitions`) are
registered into a typestore that falls back to ROS 2 Humble for everything else; if an embedded
definition does not decode a message (placeholder definitions exist in the wild), the Humble
definition of the same name is tried. Topics whose type cannot be resolved, and service-event topics,
are listed in `BagReader.skipped` and left out of iteration instead of failing.
"""

from __future__ import annotations

import dataclasses
import heapq
import os
import re
import shutil
import struct
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path, PurePath
from tempfile import TemporaryDirectory
from typing import Any, Iterable, Iterator, Optional, Sequence, Union

import yaml

from dvrkds.errors import InputError

STORAGE_SUFFIXES = {".db3": "sqlite3", ".mcap": "mcap"}
_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_SERVICE_EVENT = re.compile(r"/srv/[^/]+_Event$")

PathLike = Union[str, "os.PathLike[str]"]


def _zstd():
    try:  # Python >= 3.14
        from compression import zstd  # type: ignore[import-not-found]
    except ImportError:
        try:
            from backports import zstd  # type: ignore[no-redef]
        except ImportError:  # rosbags < 0.11 depends on zstandard instead
            import zstandard as zstd  # type: ignore[no-redef]
    return zstd


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__


def natural_key(path: Path) -> list:
    """Sort key that puts wbag_10.db3 after wbag_9.db3."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


@dataclass(frozen=True)
class TopicInfo:
    """One topic of an open bag.

    `count` is the number of messages in the storage files (not metadata.yaml's claim);
    `definition` is where its type comes from: "embedded", "ros2_humble" or "" when unresolved;
    `skip_reason` is set when the topic cannot be decoded (it is then left out of iteration).
    """

    name: str
    msgtype: str
    count: int
    definition: str
    skip_reason: Optional[str] = None

    @property
    def decodable(self) -> bool:
        return self.skip_reason is None


@dataclass(frozen=True)
class _Storage:
    """One storage file: the path the user has, the path rosbags reads, and its reader."""

    original: Path
    readable: Path
    reader: Any  # rosbags.rosbag2.Reader, opened


class BagReader:
    """A ROS 2 bag opened for reading; use as a context manager (or `open_bag`).

    Accepts a bag directory with metadata.yaml, a directory holding only storage files, a single
    .db3 / .mcap file, or a zstd file-compressed one (.db3.zstd / .mcap.zstd).

    Attributes (after opening): `path`, `storage_id`, `files` (storage files as on disk),
    `compression` ("none", "zstd file", "zstd message"), `topics` (name -> TopicInfo),
    `skipped` (name -> reason), `message_count`, `start_ns`, `end_ns` (receive time of the first /
    last message; None for an empty bag), `metadata_message_count` (metadata.yaml's claim or None),
    `notes` (one-line remarks: QoS mismatch, metadata counts that differ, non-empty sqlite WAL).
    """

    def __init__(self, path: PathLike) -> None:
        self.path = Path(path)
        self.storage_id = ""
        self.files: list[Path] = []
        self.compression = "none"
        self.topics: dict[str, TopicInfo] = {}
        self.skipped: dict[str, str] = {}
        self.message_count = 0
        self.start_ns: Optional[int] = None
        self.end_ns: Optional[int] = None
        self.metadata_message_count: Optional[int] = None
        self.notes: list[str] = []
        self._metadata: Optional[dict] = None
        self._storages: list[_Storage] = []
        self._stack: Optional[ExitStack] = None
        self._stores: dict[str, list[Any]] = {}  # msgtype -> typestores to try, in order
        self._humble: Any = None
        self._store_names: dict[int, str] = {}
        self._resolve_layout()

    # ------------------------------------------------------------------ layout
    def _resolve_layout(self) -> None:
        path = self.path
        if not path.exists():
            raise InputError(
                f"bag {path} does not exist; give a bag directory (with metadata.yaml) "
                "or a .db3 / .mcap file"
            )
        if path.is_dir():
            meta_path = path / "metadata.yaml"
            if meta_path.is_file():
                info = self._read_metadata(meta_path)
                rel = info.get("relative_file_paths") or []
                if not isinstance(rel, list):
                    raise InputError(f"bag {meta_path}: relative_file_paths is not a list; fix or remove metadata.yaml")
                files = [path / PurePath(str(x)).name for x in rel]
                if not files:
                    files = self._glob_storage(path)
                missing = [f.name for f in files if not f.exists()]
                if missing:
                    raise InputError(
                        f"bag {path}: storage file(s) listed in metadata.yaml are missing: "
                        f"{', '.join(missing)}; copy the whole bag directory"
                    )
                self._metadata = info
                self.files = files
            else:
                files = self._glob_storage(path)
                if not files:
                    raise InputError(
                        f"{path} is not a ROS 2 bag: no metadata.yaml and no .db3 / .mcap file in it"
                    )
                self.files = files
        else:
            if _storage_suffix(path) is None:
                raise InputError(
                    f"{path} is not a ROS 2 bag: expected a bag directory or a .db3 / .mcap file"
                )
            self.files = [path]
            # A storage file inside a bag directory: honour that bag's compression mode.
            meta_path = path.parent / "metadata.yaml"
            if meta_path.is_file():
                try:
                    info = self._read_metadata(meta_path)
                except InputError:
                    info = {}
                listed = {PurePath(str(x)).name for x in info.get("relative_file_paths") or []}
                if path.name in listed:
                    self._metadata = {
                        k: info.get(k) for k in ("compression_mode", "compression_format", "storage_identifier")
                    }
        ids = sorted({STORAGE_SUFFIXES[_storage_suffix(f) or ""] for f in self.files})
        self.storage_id = "+".join(ids)
        meta = self._metadata or {}
        mode = str(meta.get("compression_mode") or "").lower()
        fmt = str(meta.get("compression_format") or "").lower()
        if mode in ("", "none"):
            mode = ""
        if mode and fmt != "zstd":
            raise InputError(
                f"bag {self.path}: compression format {fmt!r} is not supported (only zstd); "
                "decompress the bag with `ros2 bag convert`"
            )
        if any(f.name.endswith(".zstd") for f in self.files):
            mode = "file"
        self.compression = f"zstd {mode}" if mode else "none"

    @staticmethod
    def _glob_storage(directory: Path) -> list[Path]:
        return sorted(
            (p for p in directory.iterdir() if p.is_file() and _storage_suffix(p) is not None),
            key=natural_key,
        )

    @staticmethod
    def _read_metadata(meta_path: Path) -> dict:
        try:
            doc = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
            raise InputError(f"bag {meta_path}: cannot read metadata.yaml ({_one_line(err)}); fix or remove it") from None
        info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
        if not isinstance(info, dict):
            raise InputError(
                f"bag {meta_path}: not a rosbag2 metadata.yaml (no rosbag2_bagfile_information); fix or remove it"
            )
        return info

    # ------------------------------------------------------------------ open / close
    def open(self) -> "BagReader":
        if self._stack is not None:
            return self
        from rosbags.rosbag2 import Reader

        self.notes, self.skipped, self._stores, self._store_names = [], {}, {}, {}
        stack = ExitStack()
        try:
            tmpdir: Optional[str] = None
            for original in self.files:
                readable = original
                if original.name.endswith(".zstd"):
                    if tmpdir is None:
                        tmpdir = stack.enter_context(TemporaryDirectory(prefix="dvrkds-bag-"))
                    readable = Path(tmpdir, original.name[: -len(".zstd")])
                    try:
                        with original.open("rb") as raw, _zstd().open(raw, "rb") as src, readable.open("wb") as dst:
                            shutil.copyfileobj(src, dst, 1 << 20)
                    except Exception as err:  # noqa: BLE001 - any decoder error means a bad file
                        raise InputError(
                            f"bag file {original}: cannot decompress it ({_one_line(err)}); "
                            "the file is truncated or corrupt, copy it again"
                        ) from None
                try:
                    reader = Reader(readable)
                    reader.open()
                except Exception as err:  # noqa: BLE001 - rosbags/apsw/OS errors alike
                    if _storage_suffix(original) != ".db3":
                        raise _corrupt(original, err) from None
                    try:  # e.g. rosbags 0.11 fails on Jazzy's "unknown" definition encoding
                        reader = _SqliteFallback(readable)
                    except Exception:  # noqa: BLE001
                        raise _corrupt(original, err) from None
                stack.callback(reader.close)
                self._storages.append(_Storage(original, readable, reader))
            self._stack = stack
            self._collect_topics()
            self._build_types()
        except BaseException:
            self._storages = []
            self._stack = None
            stack.close()
            raise
        return self

    def close(self) -> None:
        stack, self._stack = self._stack, None
        self._storages = []
        if stack is not None:
            stack.close()

    def __enter__(self) -> "BagReader":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._stack is not None

    def _check_open(self) -> None:
        if self._stack is None:
            raise RuntimeError("BagReader is not open; use `with open_bag(path) as bag:`")

    # ------------------------------------------------------------------ topics
    def _collect_topics(self) -> None:
        msgtypes: dict[str, set[str]] = {}
        counts: dict[str, int] = {}
        starts, ends, total = [], [], 0
        for st in self._storages:
            for conn in st.reader.connections:
                msgtypes.setdefault(conn.topic, set()).add(conn.msgtype)
                counts[conn.topic] = counts.get(conn.topic, 0) + int(conn.msgcount)
            n = int(st.reader.message_count)
            total += n
            if n:
                starts.append(int(st.reader.start_time))
                ends.append(int(st.reader.end_time) - 1)  # rosbags' end_time is one past the last
        meta = self._metadata or {}
        meta_topics: dict[str, tuple[str, Optional[int], Any]] = {}
        for entry in meta.get("topics_with_message_count") or []:
            try:
                tm = entry["topic_metadata"]
                meta_topics[str(tm["name"])] = (str(tm["type"]), entry.get("message_count"), tm.get("offered_qos_profiles"))
            except (KeyError, TypeError):
                continue
        for name, (msgtype, _, _) in meta_topics.items():
            if name not in msgtypes:  # listed in metadata.yaml but absent from every storage file
                msgtypes[name] = {msgtype}
                counts[name] = 0
        if isinstance(meta.get("message_count"), int):
            self.metadata_message_count = int(meta["message_count"])
            if self.metadata_message_count != total:
                self.notes.append(
                    f"metadata.yaml says {self.metadata_message_count} messages, the storage files hold "
                    f"{total}; using the storage files"
                )
        for name, (_, mcount, _) in meta_topics.items():
            if isinstance(mcount, int) and mcount != counts.get(name, 0) and self.metadata_message_count == total:
                self.notes.append(
                    f"metadata.yaml says {mcount} messages on {name}, the storage files hold {counts[name]}"
                )
        self._note_qos_mismatch(meta_topics)
        self._note_wal()
        self.message_count = total
        self.start_ns = min(starts) if starts else None
        self.end_ns = max(ends) if ends else None
        self.topics = {}
        for name in msgtypes:
            types = sorted(msgtypes[name])
            reason = None
            if len(types) > 1:
                reason = f"recorded with several types ({', '.join(types)})"
            self.topics[name] = TopicInfo(name, types[0] if len(types) == 1 else "|".join(types), counts[name], "", reason)

    def _note_qos_mismatch(self, meta_topics: dict) -> None:
        if not meta_topics:
            return
        try:
            from rosbags.rosbag2.metadata import parse_qos
        except ImportError:  # pragma: no cover - older rosbags
            return
        bad = []
        for name, (_, _, qos_text) in meta_topics.items():
            try:
                meta_qos = parse_qos(qos_text or [])
            except Exception:  # noqa: BLE001
                continue
            for st in self._storages:
                for conn in st.reader.connections:
                    if conn.topic == name and conn.msgcount and getattr(conn.ext, "offered_qos_profiles", meta_qos) != meta_qos:
                        bad.append(name)
        if bad:
            names = ", ".join(sorted(set(bad)))
            self.notes.append(
                f"metadata.yaml's QoS profiles differ from the storage file's for {names} "
                "(rosbags reading the directory gives 0 messages); reading the storage files directly"
            )

    def _note_wal(self) -> None:
        for st in self._storages:
            wal = st.readable.with_name(st.readable.name + "-wal")
            try:
                if wal.is_file() and wal.stat().st_size > 0:
                    self.notes.append(
                        f"{wal} is not empty: messages still in the sqlite write-ahead log are not read; "
                        f"checkpoint it first (sqlite3 {st.readable.name} 'PRAGMA wal_checkpoint;')"
                    )
            except OSError:
                pass

    # ------------------------------------------------------------------ types
    def _build_types(self) -> None:
        from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

        self._humble = get_typestore(Stores.ROS2_HUMBLE)
        embedded: dict[str, Any] = {}
        embedded_types: set[str] = set()
        broken: dict[str, str] = {}
        for st in self._storages:
            for conn in st.reader.connections:
                fmt = getattr(conn.msgdef.format, "name", "NONE")
                if not (conn.msgdef.data or "").strip():
                    fmt = "NONE"  # an empty text stands for "definition not available"
                if fmt == "NONE" or conn.msgtype in embedded_types or conn.msgtype in broken:
                    continue
                try:
                    if fmt == "MSG":
                        typs = get_types_from_msg(conn.msgdef.data, conn.msgtype)
                    else:
                        sep = "=" * 80 + "\n"
                        typs = {}
                        data = conn.msgdef.data
                        if data.startswith(f"{sep}IDL: "):
                            for part in data.split(sep)[1:]:
                                typs.update(get_types_from_idl(part.split("\n", 1)[1]))
                        else:
                            typs.update(get_types_from_idl(data))
                except Exception as err:  # noqa: BLE001 - bad embedded text: fall back to Humble
                    broken[conn.msgtype] = _one_line(err)
                    continue
                embedded.update(typs)
                embedded_types.add(conn.msgtype)
        emb_store = None
        if embedded:
            emb_store = get_typestore(Stores.ROS2_HUMBLE)
            for name, definition in embedded.items():  # embedded definitions win over Humble's
                have = emb_store.fielddefs.get(name)
                if have is not None and not _same_fields(have, definition):
                    emb_store.fielddefs.pop(name, None)
                    emb_store.types.pop(name, None)
            try:
                emb_store.register(embedded)
            except Exception:  # noqa: BLE001 - conflicting definitions: register one by one
                for name, definition in embedded.items():
                    try:
                        emb_store.register({name: definition})
                    except Exception:  # noqa: BLE001
                        embedded_types.discard(name)
        for name, info in list(self.topics.items()):
            if info.skip_reason is not None:
                self.skipped[name] = info.skip_reason
                continue
            msgtype = info.msgtype
            stores: list[tuple[str, Any]] = []
            if emb_store is not None and msgtype in embedded_types and _loadable(emb_store, msgtype):
                stores.append(("embedded", emb_store))
            if _loadable(self._humble, msgtype):
                stores.append(("ros2_humble", self._humble))
            reason = None
            if _SERVICE_EVENT.search(msgtype) or name.endswith("/_service_event"):
                reason = "service-event topic (not decoded)"
            elif not stores:
                why = f"embedded definition does not parse ({broken[msgtype]})" if msgtype in broken else (
                    "no embedded definition and not a ROS 2 Humble type"
                )
                reason = f"type {msgtype} cannot be resolved: {why}"
            if reason is None and len(stores) == 2 and _hash(stores[0][1], msgtype) != _hash(stores[1][1], msgtype):
                stores = self._probe(name, msgtype, stores)
            definition = stores[0][0] if stores else ""
            self.topics[name] = TopicInfo(name, msgtype, info.count, definition, reason)
            if reason is not None:
                self.skipped[name] = reason
            else:
                self._stores[msgtype] = [s for _, s in stores]
                self._store_names[id(stores[0][1])] = stores[0][0]
                for label, store in stores:
                    self._store_names[id(store)] = label

    def _probe(self, topic: str, msgtype: str, stores: list) -> list:
        """The embedded definition differs from Humble's: keep the one that decodes the first message."""
        for st in self._storages:
            conns = [c for c in st.reader.connections if c.topic == topic]
            if not conns:
                continue
            gen = st.reader.messages(connections=conns)
            try:
                _, _, data = next(gen)
            except StopIteration:
                continue
            except Exception:  # noqa: BLE001 - unreadable file: iteration reports it later
                return stores
            finally:
                gen.close()
            if data[:4] == _ZSTD_MAGIC:
                data = _zstd().decompress(bytes(data))
            for k, (_, store) in enumerate(stores):
                try:
                    store.deserialize_cdr(data, msgtype)
                except Exception:  # noqa: BLE001
                    continue
                return stores[k:] + stores[:k]
            return stores
        return stores

    # ------------------------------------------------------------------ access
    def require_topic(self, topic: str, msgtypes: Optional[Sequence[str]] = None) -> TopicInfo:
        """The TopicInfo of `topic`, or one InputError: missing (with the available topics),
        of another type than `msgtypes`, or not decodable."""
        self._check_open()
        info = self.topics.get(topic)
        if info is None:
            avail = ", ".join(sorted(self.topics)) or "none"
            raise InputError(
                f"bag {self.path}: topic {topic} is not in the bag (available topics: {avail}); "
                "fix the topic name (params.yaml ingest.topics) or record it"
            )
        if msgtypes is not None and info.msgtype not in msgtypes:
            expected = " or ".join(msgtypes)
            raise InputError(
                f"bag {self.path}: topic {topic} has type {info.msgtype}, expected {expected}; "
                "map the right topic in params.yaml ingest.topics"
            )
        if info.skip_reason is not None:
            raise InputError(f"bag {self.path}: topic {topic} cannot be decoded: {info.skip_reason}")
        return info

    def raw_messages(
        self,
        topics: Optional[Iterable[str]] = None,
        start: Optional[int] = None,
        stop: Optional[int] = None,
    ) -> Iterator[tuple[str, int, bytes]]:
        """Yield (topic, receive_ns, cdr_bytes) over all storage files in receive-time order.

        Message-compressed payloads are decompressed. `start` / `stop`: receive-time window
        [start, stop) in ns. Memory stays bounded: storage files are streamed and merged.
        """
        self._check_open()
        wanted = None if topics is None else set(topics)
        gens = []
        for st in self._storages:
            conns = [c for c in st.reader.connections if wanted is None or c.topic in wanted]
            if conns:
                gens.append(self._storage_messages(st, conns, start, stop))
        if len(gens) == 1:
            yield from gens[0]
        else:
            yield from heapq.merge(*gens, key=lambda m: m[1])

    def _storage_messages(self, st: _Storage, conns: list, start, stop) -> Iterator[tuple[str, int, bytes]]:
        zstd = None
        try:
            for conn, stamp, data in st.reader.messages(connections=conns, start=start, stop=stop):
                if data[:4] == _ZSTD_MAGIC:  # message-mode compression (CDR starts with 00 0x)
                    if zstd is None:
                        zstd = _zstd()
                    data = zstd.decompress(bytes(data))
                yield conn.topic, int(stamp), data
        except InputError:
            raise
        except Exception as err:  # noqa: BLE001 - apsw / rosbags / zstd / OS errors mid-file
            raise _corrupt(st.original, err) from None

    def iter_messages(
        self,
        topics: Optional[Iterable[str]] = None,
        start: Optional[int] = None,
        stop: Optional[int] = None,
    ) -> Iterator[tuple[str, int, Any]]:
        """Yield (topic, receive_ns, deserialized message) in receive-time order.

        `topics=None` means every decodable topic (skipped ones are left out); a topic named
        explicitly must exist and be decodable, else one InputError.
        """
        self._check_open()
        if topics is None:
            names = [n for n, t in self.topics.items() if t.decodable]
        else:
            names = list(dict.fromkeys(topics))
            for name in names:
                self.require_topic(name)
        index: dict[str, int] = {n: 0 for n in names}
        for topic, stamp, data in self.raw_messages(names, start, stop):
            i = index[topic]
            index[topic] = i + 1
            yield topic, stamp, self.deserialize(topic, data, i)

    def deserialize(self, topic: str, data: bytes, index: Optional[int] = None) -> Any:
        """Deserialize one CDR payload of `topic` (embedded definition first, then Humble)."""
        info = self.topics[topic]
        stores = self._stores.get(info.msgtype)
        if not stores:
            raise InputError(f"bag {self.path}: topic {topic} cannot be decoded: {info.skip_reason}")
        first_err: Optional[BaseException] = None
        for k, store in enumerate(stores):
            try:
                msg = store.deserialize_cdr(data, info.msgtype)
            except Exception as err:  # noqa: BLE001
                first_err = first_err or err
                continue
            if k:  # this definition works where the first did not: keep it
                self._stores[info.msgtype] = stores[k:] + stores[:k]
                label = self._store_names.get(id(store), info.definition)
                for name, other in self.topics.items():
                    if other.msgtype == info.msgtype:
                        self.topics[name] = dataclasses.replace(other, definition=label)
            return msg
        where = f"message {index}" if index is not None else "a message"
        raise InputError(
            f"bag {self.path}: topic {topic}: {where} cannot be decoded as {info.msgtype} "
            f"({_one_line(first_err) if first_err else 'unknown error'}); the file is corrupt or the type differs"
        )

    def topic_times(self, topics: Optional[Iterable[str]] = None) -> dict[str, tuple[int, Optional[int], Optional[int]]]:
        """Per topic: (count, first receive ns, last receive ns), from the storage indexes.

        sqlite3: one SQL aggregate per file; mcap: the chunk message indexes (no decompression);
        other cases (unindexed mcap): a scan of the raw records.
        """
        self._check_open()
        wanted = set(self.topics) if topics is None else set(topics)
        out: dict[str, list] = {t: [0, None, None] for t in wanted}

        def add(topic: str, n: int, lo: Optional[int], hi: Optional[int]) -> None:
            if topic not in out or not n:
                return
            acc = out[topic]
            acc[0] += n
            acc[1] = lo if acc[1] is None else min(acc[1], lo)
            acc[2] = hi if acc[2] is None else max(acc[2], hi)

        for st in self._storages:
            conns = [c for c in st.reader.connections if c.topic in wanted]
            if not conns:
                continue
            stats = None
            try:
                stats = _index_times(st.reader, conns)
            except Exception:  # noqa: BLE001 - fall back to scanning
                stats = None
            if stats is None:
                stats = {}
                for topic, stamp, _ in self._storage_messages(st, conns, None, None):
                    s = stats.setdefault(topic, [0, stamp, stamp])
                    s[0] += 1
                    s[1] = min(s[1], stamp)
                    s[2] = max(s[2], stamp)
            for topic, (n, lo, hi) in stats.items():
                add(topic, n, lo, hi)
        return {t: (v[0], v[1], v[2]) for t, v in out.items()}


class _SqliteFallback:
    """Minimal read-only rosbag2 sqlite3 storage reader, used only where rosbags' own reader fails
    on a readable database (definitions with an encoding it does not know, such as "unknown").
    Offers the subset of `rosbags.rosbag2.Reader` that BagReader uses."""

    def __init__(self, path: Path) -> None:
        import sqlite3

        from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition, MessageDefinitionFormat

        self.path = path
        self.dbconn = sqlite3.connect(f"file:{path}?immutable=1", uri=True)
        self.storage = self
        try:
            cur = self.dbconn.cursor()
            tables = {r[0] for r in cur.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if not {"messages", "topics"} <= tables:
                raise ValueError("database has no messages / topics tables")
            defs: dict[str, MessageDefinition] = {}
            if "message_definitions" in tables:
                fmts = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL}
                for name, enc, text in cur.execute(
                    "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
                ):
                    fmt = fmts.get(enc)
                    defs[name] = MessageDefinition(fmt, text) if fmt and text else MessageDefinition(MessageDefinitionFormat.NONE, "")
            none = MessageDefinition(MessageDefinitionFormat.NONE, "")
            self.connections = [
                Connection(cid, topic, msgtype, defs.get(msgtype, none), "", int(n), ConnectionExtRosbag2(fmt, []), self)
                for cid, topic, msgtype, fmt, n in cur.execute(
                    "SELECT topics.id, name, type, serialization_format, count(messages.id) FROM topics "
                    "LEFT JOIN messages ON topics.id = messages.topic_id GROUP BY topics.id ORDER BY topics.id"
                )
            ]
            lo, hi, n = cur.execute("SELECT MIN(timestamp), MAX(timestamp), COUNT(*) FROM messages").fetchone()
        except Exception:
            self.dbconn.close()
            raise
        self.message_count = int(n)
        self.start_time = int(lo) if lo is not None else 2**63 - 1
        self.end_time = int(hi) + 1 if hi is not None else 0

    def messages(self, connections=(), start=None, stop=None):
        cmap = {c.id: c for c in (connections or self.connections)}
        query = "SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN (%s)" % ",".join("?" * len(cmap))
        args: list = list(cmap)
        if start is not None:
            query += " AND timestamp >= ?"
            args.append(start)
        if stop is not None:
            query += " AND timestamp < ?"
            args.append(stop)
        for cid, stamp, data in self.dbconn.execute(query + " ORDER BY timestamp", args):
            yield cmap[cid], stamp, data

    def close(self) -> None:
        self.dbconn.close()


def _storage_suffix(path: Path) -> Optional[str]:
    name = path.name
    if name.endswith(".zstd"):
        name = name[: -len(".zstd")]
    suffix = PurePath(name).suffix
    return suffix if suffix in STORAGE_SUFFIXES else None


def _corrupt(path: Path, err: BaseException) -> InputError:
    kind = STORAGE_SUFFIXES.get(_storage_suffix(path) or "", "storage")
    detail = _one_line(err)
    for text in (repr(str(path)), str(path)):
        detail = detail.replace(text, "")
    if detail.startswith("Cannot open database"):
        detail = detail.rsplit(":", 1)[-1]
    detail = " ".join(detail.replace("File  ", "File ").split()).strip(" :.") or type(err).__name__
    hint = (
        f"`mcap recover {path.name} -o fixed.mcap`" if kind == "mcap" else f"`sqlite3 {path.name} .recover`"
    )
    return InputError(
        f"bag file {path}: cannot read it as {kind} ({detail}); the file is truncated or corrupt: "
        f"copy it again, or salvage it with {hint}"
    )


def _same_fields(have: Any, new: Any) -> bool:
    try:
        a = [(f[0].lower(), f[1]) for f in have[1]]
        b = [(f[0].lower(), f[1]) for f in new[1]]
    except (TypeError, IndexError):
        return False
    return a == b


def _hash(store: Any, msgtype: str) -> str:
    try:
        return str(store.hash_rihs01(msgtype))
    except Exception:  # noqa: BLE001
        return ""


def _loadable(store: Any, msgtype: str) -> bool:
    if msgtype not in store.fielddefs:
        return False
    try:
        store.get_msgdef(msgtype)
    except Exception:  # noqa: BLE001 - a nested type is missing or the definition is broken
        return False
    return True


def _index_times(reader: Any, conns: list) -> Optional[dict[str, list]]:
    """(count, first, last) per topic from a storage file's index, or None when it has none."""
    storage = getattr(reader, "storage", None)
    ids = {c.id: c.topic for c in conns}
    dbconn = getattr(storage, "dbconn", None)
    if dbconn is not None:
        out: dict[str, list] = {}
        rows = dbconn.execute(
            "SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages GROUP BY topic_id"
        )
        for cid, n, lo, hi in rows:
            if cid in ids and n:
                acc = out.setdefault(ids[cid], [0, lo, hi])
                acc[0] += n
                acc[1] = min(acc[1], lo)
                acc[2] = max(acc[2], hi)
        return out
    chunks = getattr(storage, "chunks", None)
    bio = getattr(storage, "bio", None)
    if not chunks or bio is None:
        return None
    import numpy as np

    out = {}
    for chunk in chunks:
        for cid, offset in chunk.message_index_offsets.items():
            if cid not in ids:
                continue
            bio.seek(offset)
            op, _length, channel_id, nbytes = struct.unpack("<BQHI", bio.read(15))
            if op != 0x07 or channel_id != cid:
                return None
            pairs = np.frombuffer(bio.read(nbytes), dtype="<u8").reshape(-1, 2)
            if not len(pairs):
                continue
            lo, hi = int(pairs[:, 0].min()), int(pairs[:, 0].max())
            acc = out.setdefault(ids[cid], [0, lo, hi])
            acc[0] += len(pairs)
            acc[1] = min(acc[1], lo)
            acc[2] = max(acc[2], hi)
    return out


def open_bag(path: PathLike) -> BagReader:
    """Open a bag (directory, .db3 / .mcap file, split, compressed); close it, or use `with`."""
    return BagReader(path).open()


def iter_messages(
    reader: BagReader,
    topics: Optional[Iterable[str]] = None,
    start: Optional[int] = None,
    stop: Optional[int] = None,
) -> Iterator[tuple[str, int, Any]]:
    """(topic, receive_ns, msg) in receive-time order; see `BagReader.iter_messages`."""
    return reader.iter_messages(topics, start, stop)
