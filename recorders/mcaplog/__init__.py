"""aoi-trace's MCAP log (docs/log-format.md), in the order of the data:

- ``schema``: the topic contract — topics, protobuf schemas, the fixed wire layout of each message;
- the one record layer, shared by the writer, the reader, ``info --check`` and ``recover``:
  ``records`` (each record's layout, the ``mcap`` package's classes read bounds-checked, the
  recorder's Message record), ``walk`` (the walk over a file's records), ``chunks`` (compress,
  load: decompress + size + CRC; message indexes and headers), ``summary`` (the one summary writer);
- record: ``encode`` (a block's messages as whole arrays), ``writer`` (``McapRecorder``);
- read: ``fast`` (the recorder's chunks), ``decoding`` (any writer's, by schema), ``assemble``
  (columns into blocks), ``logconfig``, ``chunk_process`` (a child that reads ahead), ``reader`` (``open_log``);
- look and repair: ``describe`` (info), ``check`` (info --check), ``recover``; ``doctor`` re-exports the three.
"""
