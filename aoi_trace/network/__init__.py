"""Model/theory/simulate for many loops on one channel: the network, its schedules, its theory, its simulator.

DESIGN §10 and docs/theory.md §Many loops on one channel. Core layer: pure functions, no I/O.

- :mod:`aoi_trace.network.model`: loops, networks and schedule specs (``round-robin``,
  ``cyclic:2,1,3,1``, ``random:1=0.5,2=0.5``, ``max-age``, ``max-error``, ``optimal``, ``index``), and a
  network from a parsed TOML description;
- :mod:`aoi_trace.network.theory`: each loop's exact E[f(Δ_i)], E[Δ_i] and LQ cost;
- :mod:`aoi_trace.network.simulator`: the N loops slot by slot, one packet in flight;
- :mod:`aoi_trace.network.optimal`: the optimal age-based schedule (an SMDP on a bracketed age grid);
- :mod:`aoi_trace.network.index`: each loop's Whittle-type index; :mod:`aoi_trace.network.bound`:
  the Lagrangian lower bound on any schedule's total (docs/theory.md §Optimal schedules).
"""
