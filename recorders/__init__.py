"""Record → MCAP → read, and view: the sinks and sources of blocks (imports the core only).

Three rooms, by role:

- :mod:`aoi_trace.recorders.mcaplog`: aoi-trace's own MCAP log — the topic contract, the one record
  layer, the writer, the reader, ``info``, ``info --check`` and ``recover``;
- :mod:`aoi_trace.recorders.bags`: the stamps of any MCAP topic (ROS 2 bags, foreign logs): where a
  stamp is, ROS and protobuf decoding, the fixed-offset fast path;
- :mod:`aoi_trace.recorders.viewer`: Rerun — the sinks of blocks and of stamps, the viewer's processes.

And :mod:`~aoi_trace.recorders.log_delays`, the delays of a recorded log or bag as a channel's delay sequence.
"""
