#!/usr/bin/env bash
# The main job on the embedded default: see README.md.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/env.sh"
cd "$root"
exec .venv/bin/dvrkds demo -w "$root" "$@"
