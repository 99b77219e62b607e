"""``samalm llm serve`` (the embedded model) and ``samalm llm fake`` (the TEST DOUBLE)."""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
import threading

from samalm.errors import ConfigError

__all__ = ["configure_parser", "run"]


def configure_parser(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="llm_command", required=True)
    serve = sub.add_parser("serve", help="serve SmolLM2-135M-Instruct (llama.cpp) on this machine")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8080)
    serve.add_argument("--threads", type=int, default=None, help="CPU threads (default: <= 4)")
    serve.add_argument("--cache", action="store_true", help="llama.cpp RAM prompt-state cache")
    serve.add_argument("--library-sampler", action="store_true",
                       help="llama-cpp-python's own sampler instead of grammar-last greedy "
                            "sampling (the same answers at temperature 0, slower)")
    serve.add_argument("--ready-timeout", type=float, default=120.0)

    fake = sub.add_parser(
        "fake", help="TEST DOUBLE: a fake OpenAI-compatible server with scripted faults"
    )
    from samalm.llm.fake import FAKE_DIALECTS, FAKE_PARAMS, FAULTS

    fake.add_argument("--host", default="127.0.0.1")
    fake.add_argument("--port", type=int, default=0, help="0 = any free port (printed)")
    fake.add_argument("--latency", type=float, default=0.0, help="seconds per answer")
    fake.add_argument("--fault", default="none", choices=FAULTS)
    fake.add_argument("--dialect", default="any", choices=FAKE_DIALECTS)
    fake.add_argument("--slow-s", type=float, default=30.0, help="delay of the 'slow' fault")
    fake.add_argument("--slots", type=int, default=0,
                      help="chat requests served at once, the rest queued (0: no limit)")
    fake.add_argument("--params", default="any", choices=FAKE_PARAMS,
                      help="'reasoning': refuse max_tokens and temperature != 1 as OpenAI's "
                      "reasoning models do; 'strict_schema': refuse length keywords in a "
                      "strict json_schema")
    fake.add_argument("--reasoning-tokens", type=int, default=0,
                      help="tokens each answer spends reasoning first (default 0)")
    fake.add_argument("--retry-after-s", type=float, default=0.3,
                      help="the wait that the 'ratelimit' fault asks for (default 0.3)")
    fake.add_argument("--base-path", default="/v1",
                      help="the API's path: /v1/models, /v1/chat/completions by default")
    fake.add_argument("--api-key-env", default=None,
                      help="require 'Authorization: Bearer $VAR' (HTTP 401 otherwise)")


def run(args: argparse.Namespace) -> int:
    if args.llm_command == "fake":
        return _run_fake(args)
    return _run_serve(args)


def _run_fake(args: argparse.Namespace) -> int:
    from samalm.llm.fake import main_async

    if args.latency < 0 or args.slow_s < 0 or args.retry_after_s < 0:
        raise ConfigError("--latency, --slow-s and --retry-after-s must be >= 0")
    if args.slots < 0:
        raise ConfigError(f"--slots: must be >= 0 (0: no limit), got {args.slots}")
    if args.reasoning_tokens < 0:
        raise ConfigError(f"--reasoning-tokens: must be >= 0, got {args.reasoning_tokens}")
    if not args.base_path.startswith("/"):
        raise ConfigError(f"--base-path: must start with '/', got {args.base_path!r}")
    if not 0 <= args.port < 65536:
        raise ConfigError(f"--port: must be in 0..65535 (0: any free port), got {args.port}")
    return asyncio.run(main_async(host=args.host, port=args.port, latency=args.latency,
                                  fault=args.fault, dialect=args.dialect, slow_s=args.slow_s,
                                  api_key_env=args.api_key_env, slots=args.slots,
                                  params=args.params, reasoning_tokens=args.reasoning_tokens,
                                  retry_after_s=args.retry_after_s,
                                  base_path=args.base_path))


def _run_serve(args: argparse.Namespace) -> int:
    from samalm.llm.embedded import EmbeddedServer

    if not 0 < args.port < 65536:
        raise ConfigError(f"--port: must be in 1..65535, got {args.port}")
    if args.threads is not None and args.threads < 1:
        raise ConfigError(f"--threads: must be >= 1, got {args.threads}")
    if not args.ready_timeout > 0:  # NaN too
        raise ConfigError(f"--ready-timeout: must be > 0 seconds, got {args.ready_timeout:g}")
    stop = threading.Event()

    def _on_signal(_sig: int, _frame: object) -> None:
        stop.set()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    srv = EmbeddedServer(host=args.host, port=args.port, n_threads=args.threads,
                         cache=args.cache, ready_timeout_s=args.ready_timeout,
                         inherit_output=True, grammar_last=not args.library_sampler)
    try:
        url = srv.start()
        print(f"samalm llm serve: SmolLM2-135M-Instruct at {url}/v1 (Ctrl-C stops)",
              file=sys.stderr, flush=True)
        while not stop.wait(0.5):
            if srv.proc is None or srv.proc.poll() is not None:
                print("samalm llm serve: the llama.cpp server exited", file=sys.stderr)
                return 1
        return 0
    finally:
        srv.stop()
        for s, h in old.items():
            signal.signal(s, h)
