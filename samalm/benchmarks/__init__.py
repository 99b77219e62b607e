"""Runtime benchmarks behind ``samalm bench KIND`` (issue 9: the LLM is all a step waits for).

One module per benchmark, each with a pure ``run_*`` coroutine/function returning a dict that
``samalm.bench_cli`` prints as human-readable lines followed by ONE JSON line:

* :mod:`.step`      step wall time through the real runtime against the fake LLM with a fixed
                    latency (or one per robot, ``--latencies``), its ratio to the critical path,
                    and the sequential (naive) design;
* :mod:`.overhead`  the same with latency 0: framework ms per step, Zenoh messages per step;
* :mod:`.latency`   observation-to-command round trip over Zenoh with a zero-latency actor;
* :mod:`.sweep`     wall time of the Table I sweep with the zero-latency fake LLM;
* :mod:`.llm`       seconds and tokens per decision with the embedded model, prefix caching;
* :mod:`.soak`      a long run through one set of processes: memory, files, threads, drift;
* :mod:`.startup`   launch to the team's first move, and every process's start-up CPU;
* :mod:`.realtime`  in real time: how old each executed command is, how late the ticks run.

Shared pieces: :mod:`.stats` (percentiles, machine facts), :mod:`.setup` (configurations that
force re-query rounds, scale the arena for big teams), :mod:`.episodes` (run episodes through
``samalm.runtime.launcher`` and read per-step timings from the records), :mod:`.counter`
(count Zenoh messages of one run namespace), :mod:`.sequential` (the naive in-process loop).

The fake LLM server used here is the TEST DOUBLE ``samalm llm fake``; benchmarks never time
anything inside tests (tests only check the JSON's fields and sanity).
"""
