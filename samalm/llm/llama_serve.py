"""``python -m samalm.llm.llama_serve ARGS``: llama-cpp-python's server, grammar-last sampling.

The same server and arguments as ``python -m llama_cpp.server``, with
:func:`samalm.llm.grammar_last.install` applied first: greedy answers under a JSON grammar are
the library's, token for token, and generated 1.36x faster on a 2-core CPU (README,
"The embedded model"). :class:`samalm.llm.embedded.EmbeddedServer` starts it.
"""

from __future__ import annotations

import sys

from samalm.llm import grammar_last


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    on = grammar_last.install()
    # One line in the server's log, so that a run says which sampler served it.
    print("samalm llama_serve: grammar-last greedy sampling "
          + ("on" if on else "unavailable (this llama-cpp-python lacks its API); "
             "the library's sampler serves"), file=sys.stderr, flush=True)
    from llama_cpp.server.__main__ import main as serve

    sys.argv = ["llama_cpp.server", *args]  # the library's argparse reads sys.argv
    serve()


if __name__ == "__main__":
    main()
