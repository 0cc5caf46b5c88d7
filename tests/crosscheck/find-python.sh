#!/bin/sh
# Prints the Python the cross-check's virtual environment is made with:
# the first of python3.12, python3.13 (on PATH or installed by pyenv) and
# python3 that is at least 3.12 (the pinned tifffile and numpy need it),
# else the first that runs (requirements.txt then picks older pins).
# Nothing printed: no Python at all.
root=$(pyenv root 2>/dev/null || true)
set -- python3.12 python3.13
if [ -n "$root" ]; then
  for p in "$root"/versions/3.12*/bin/python3 "$root"/versions/3.13*/bin/python3; do
    [ -x "$p" ] && set -- "$@" "$p"
  done
fi
set -- "$@" python3 /usr/bin/python3
fallback=
for p in "$@"; do
  "$p" -c 'import sys' >/dev/null 2>&1 || continue
  if "$p" -c 'import sys; sys.exit(sys.version_info < (3, 12))' >/dev/null 2>&1; then
    command -v "$p"
    exit 0
  fi
  [ -n "$fallback" ] || fallback=$(command -v "$p")
done
[ -n "$fallback" ] && echo "$fallback"
exit 0
