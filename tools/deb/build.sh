#!/usr/bin/env bash
# make deb: gatewayd's Debian package, built by dpkg-buildpackage from a copy of this working tree (the files git
# tracks or would track) under OUT (default build/deb), where the .deb, .buildinfo and .changes land; then lintian.
# The build dependencies of debian/control (and lintian) are installed with apt-get when missing.
set -euo pipefail
src=$(cd "$(dirname "$0")/../.." && pwd)
out=$(mkdir -p "${1:-$src/build/deb}" && cd "${1:-$src/build/deb}" && pwd)
cd "$src"

if ! dpkg-checkbuilddeps debian/control 2>/dev/null || ! command -v lintian >/dev/null; then
  [ "$(id -u)" -eq 0 ] || { echo "tools/deb/build.sh: missing build dependencies; as root: apt-get build-dep ./" \
                                 "&& apt-get install lintian" >&2; exit 1; }
  echo "tools/deb/build.sh: installing the build dependencies of debian/control and lintian" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get build-dep -y -qq ./ >/dev/null
  apt-get install -y -qq --no-install-recommends lintian >/dev/null
fi

version=$(dpkg-parsechangelog -S Version)
pyversion=$(python3 -c 'import tomllib; print(tomllib.load(open("pyproject.toml", "rb"))["project"]["version"])')
[ "$version" = "$pyversion" ] || { echo "tools/deb/build.sh: debian/changelog says $version," \
                                       "pyproject.toml $pyversion: add a changelog entry (dch -v $pyversion)" >&2; exit 1; }
tree="$out/gatewayd-$version"
rm -rf "$tree" "$out"/gatewayd_"$version"_*
mkdir -p "$tree"
git ls-files -z --cached --others --exclude-standard |
  while IFS= read -r -d '' f; do [ -e "$f" ] && printf '%s\0' "$f"; done |
  tar --null -T - -cf - | tar -xf - -C "$tree"
# Debian's own python3 and tools, whatever else (pyenv, a venv) this shell's PATH puts first.
(cd "$tree" && PATH=/usr/sbin:/usr/bin:/sbin:/bin dpkg-buildpackage -us -uc -b)
rm -rf "$tree"
deb="$out/gatewayd_${version}_all.deb"
lintian --fail-on error,warning --info "$deb"
echo "built $deb"
