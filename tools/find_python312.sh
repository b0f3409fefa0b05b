#!/usr/bin/env bash
# Print the path of a working Python 3.12 interpreter, the way a user's machine offers one:
# `python3.12` on PATH, else a pyenv-installed 3.12.x, else uv-managed 3.12. Exit 1 with a message
# naming what to install when there is none.
set -u

works() { "$1" -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; }

if [ -n "${PYTHON:-}" ] && works "$PYTHON"; then echo "$PYTHON"; exit 0; fi

if command -v python3.12 >/dev/null 2>&1; then
    candidate=$(command -v python3.12)
    # A pyenv shim exists even when 3.12 is not the active version: ask pyenv for the real binary.
    if works "$candidate"; then echo "$candidate"; exit 0; fi
fi

if command -v pyenv >/dev/null 2>&1; then
    for version in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.12(\.[0-9]+)?$' | sort -t. -k3 -n -r); do
        candidate="$(pyenv root)/versions/$version/bin/python3.12"
        if works "$candidate"; then echo "$candidate"; exit 0; fi
    done
fi

for candidate in "$HOME"/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12; do
    if [ -x "$candidate" ] && works "$candidate"; then echo "$candidate"; exit 0; fi
done

if command -v uv >/dev/null 2>&1; then
    candidate=$(uv python find 3.12 2>/dev/null || true)
    if [ -n "$candidate" ] && works "$candidate"; then echo "$candidate"; exit 0; fi
fi

cat >&2 <<'MSG'
error: Python 3.12 was not found (LeRobot 0.6 needs Python >= 3.12).
Install it, then run make again, e.g. one of:
  pyenv install 3.12          (pyenv)
  apt-get install python3.12 python3.12-venv   (Debian/Ubuntu with 3.12 packages)
  uv python install 3.12      (uv)
or point make at an interpreter: make PYTHON=/path/to/python3.12 ...
MSG
exit 1
