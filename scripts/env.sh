# Sourced by the project's scripts: installs libtorch if needed and sets the build environment.
# The cargo target folder lives in the per-user cache so that every clone (and CI) reuses it.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/bootstrap-libtorch" ${SELFTRANSFER_TORCH_FLAVOUR:+--$SELFTRANSFER_TORCH_FLAVOUR}
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-${SELFTRANSFER_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/selftransfer}/target}"
cd "$ROOT"
