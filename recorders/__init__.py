"""Record → MCAP → read, and view: the sinks and sources of blocks (imports the core only).

The MCAP modules, in the order of the data:

- ``schema``: the topic contract — topics, protobuf schemas, the fixed wire layout of each message;
- the one record layer, shared by the writer, the reader, ``info --check`` and ``recover``:
  ``records`` (each record's layout, the ``mcap`` package's classes read bounds-checked, the
  recorder's Message record), ``walk`` (the walk over a file's records), ``chunks`` (compress,
  load: decompress + size + CRC; message indexes and headers), ``summary`` (the one summary writer);
- record: ``encode`` (a block's messages as whole arrays), ``mcap_writer`` (``McapRecorder``);
- read: ``fast`` (the recorder's chunks), ``decoding`` (any writer's, by schema), ``assemble``
  (columns into blocks), ``logconfig``, ``mcap_reader`` (``open_log``); ``log_delays``;
  ``stamps`` (any topic's stamps, with ``stamp_fields``, ``ros`` and ``stamp_fast``);
- look and repair: ``describe`` (info), ``check`` (info --check), ``recover``; ``mcap_doctor``
  re-exports the three.

Then the Rerun sink (``rerun_sink``) and the viewer's processes (``rerun_viewer``).
"""

# rows per series above which the Rerun sink decimates a window (10⁵ keeps the viewer, native or web,
# responsive); here so that the CLI can name it without importing rerun
DEFAULT_MAX_POINTS = 100_000
