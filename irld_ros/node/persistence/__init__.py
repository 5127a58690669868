"""Crash-safe state of the estimator node: a locked state directory (:mod:`.state_dir`), a
transition log (:mod:`.log`) and an estimate snapshot (:mod:`.snapshot`), written with the
file operations of :mod:`.files`.

State directory (:class:`StateDir`): ``state_dir``, or by default
``$ROS_HOME/irld_ros/<fully qualified node name>`` (``ROS_HOME`` defaults to ``~/.ros``),
so ``/person1/estimator`` keeps its state in ``~/.ros/irld_ros/person1/estimator`` and
``/estimator`` in ``~/.ros/irld_ros/estimator``.  It is created with mode 0700; a path
that is a symbolic link, not a directory, under a file, owned by another user or not
writable is refused with one sentence (:class:`~irld_ros.core.errors.StateDirError`).
The node holds an exclusive ``flock`` on ``state.lock`` inside it for its whole life,
so a second node on the same directory refuses to start.  (Every file name here has a
dot, which no ROS node name has, so the state directory of ``/a`` never collides with the
files of ``/a/b``'s directory inside it.)

Transition log ``transitions.log`` (append-only, little-endian)::

    header  : b"IRLDLOG2" + 32-byte SHA-256 of the map (see :func:`map_fingerprint`)
    record* : u32 payload length (104) | u32 CRC-32 of the payload | payload
    payload : i64 seq | i64 s | i64 a | i64 s_next | i64 episode | i64 stamp_ns | i64 task
              | f64 x | f64 y | f64 std | f64 x_next | f64 y_next | f64 std_next

``x, y, std`` is the observed pose of s (map frame, m) and its standard deviation, and
``x_next, y_next, std_next`` that of s' (NaN where none was kept), so the observation
model (``pose_noise_std``) can refit from the log; ``task`` is the episode's task, an
index into the goals of ``tasks.json`` (:mod:`irld_ros.node.tasks`).  A log of the older
``IRLDLOG1`` format (records without poses or task, its map fingerprint counting the
goal) is rewritten in this one on open, its records task 0, the old file kept aside as
``transitions.log.v1-<time>``.

Each record is handed to the kernel with one ``write`` as soon as the transition is
accepted, so a process killed with SIGKILL loses none; ``fsync`` runs every
``log_sync_period`` seconds (and on ``~/save`` and shutdown), bounding the loss on power
failure.  A write that fails (a full disk) raises nothing: the records stay in memory
(:attr:`TransitionLog.pending`), the reason is in :attr:`TransitionLog.error`, and the
write is retried on a later append or sync; bytes already written are never rewritten.

On open (:func:`scan_records`) every record whose checksum holds is recovered: after a
damaged record the reader resynchronises on the next position that frames an intact
record.  Fewer than one record's bytes after the last intact record are a torn tail
(a write cut short) and are cut off.  Any other damage is counted
(:attr:`TransitionLog.skipped_records`), the damaged file is kept aside
(``transitions.log.damaged-<time>``) and the log is rewritten with the intact records.  A
log written for another map (other fingerprint) is kept whole under that map's name
(``transitions.<16 hex digits of its fingerprint>.log``, :func:`~.log.park`) and comes
back when that map does (``tasks.json`` likewise).  A log that is empty, has no valid
header or is a symbolic link is moved aside whole (``.damaged-``, ``.link-``; ``.stale-``
where another map's name is taken) and a new one started.  Set-aside names carry the time
to the nanosecond and a counter, and a name that exists is never reused.  A reset
replaces the log atomically; nothing else removes records from it.

Atomic replacement (:func:`atomic_write`): write ``<name>.tmp`` (created afresh with
``O_EXCL``, so a planted file or symbolic link there is never written through), fsync,
rename over ``<name>`` (which replaces a symbolic link rather than following it), fsync
the directory.  A failed write removes the temporary; stale temporaries (a SIGKILL during
a save) are removed when the state directory is opened.

Estimate snapshot ``estimate.json``: the last published estimate with the sequence
number of the newest transition it used, written atomically after each update, so it is
either the old or the new snapshot, never a torn one.  It carries the SHA-256 of its
content and the fingerprint of its map; one that fails either check, or whose content is
not a usable estimate of the map (:func:`check_snapshot`), is set aside, never published,
and the estimate refitted from the log.  ``map.yaml`` (``~/save``): the map
in the core's YAML format, written atomically too.
"""

from .files import LOCK_NAME, LOG_NAME, MAP_NAME, SNAPSHOT_NAME, TEMPORARIES, TMP_SUFFIX, atomic_write, set_aside
from .log import TransitionLog, logged_records
from .records import HEADER_SIZE, MAGIC, RECORD_SIZE, LogScan, decode_records, encode_record, scan_records
from .snapshot import (
    SNAPSHOT_VERSION,
    SnapshotDamaged,
    check_snapshot,
    estimate_from_snapshot,
    estimate_to_snapshot,
    map_fingerprint,
    read_snapshot,
    remove_snapshot,
    write_map,
    write_snapshot,
)
from .state_dir import StateDir, default_state_dir

__all__ = [
    "HEADER_SIZE",
    "LOCK_NAME",
    "LOG_NAME",
    "LogScan",
    "MAGIC",
    "MAP_NAME",
    "RECORD_SIZE",
    "SNAPSHOT_NAME",
    "SNAPSHOT_VERSION",
    "SnapshotDamaged",
    "StateDir",
    "TEMPORARIES",
    "TMP_SUFFIX",
    "TransitionLog",
    "atomic_write",
    "check_snapshot",
    "decode_records",
    "default_state_dir",
    "encode_record",
    "estimate_from_snapshot",
    "estimate_to_snapshot",
    "logged_records",
    "map_fingerprint",
    "read_snapshot",
    "remove_snapshot",
    "scan_records",
    "set_aside",
    "write_map",
    "write_snapshot",
]
