#!/bin/sh
# The compose "llm" service. SAMALM_LLM_SERVER picks what it runs:
#   embedded (default)  the bundled SmolLM2 model behind llama.cpp's OpenAI-compatible server
#   fake                the deterministic test server (no model; for CI and quick tries)
#   none                nothing: robots use the external SAMALM_LLM_URL, and this service only
#                       reports (healthcheck) whether that endpoint answers, so robots still
#                       start after the LLM is reachable.
set -eu
PORT=${SAMALM_LLM_PORT:-8080}
case "${SAMALM_LLM_SERVER:-embedded}" in
  embedded) exec samalm llm serve --host 0.0.0.0 --port "$PORT" ${SAMALM_LLM_ARGS:-} ;;
  fake)     exec samalm llm fake --host 0.0.0.0 --port "$PORT" ${SAMALM_LLM_ARGS:-} ;;
  none)     echo "llm: using external endpoint ${SAMALM_LLM_URL:?set SAMALM_LLM_URL}" >&2
            exec sleep infinity ;;
  *)        echo "llm: SAMALM_LLM_SERVER must be embedded, fake or none, got '$SAMALM_LLM_SERVER'" >&2
            exit 2 ;;
esac
