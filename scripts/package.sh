#!/usr/bin/env bash
# Builds the Debian package of the on-board program: firmware-host and groundctl, the systemd
# unit template firmware-host@.service, the udev rule, and the default configuration under
# /etc/firmware-host as conffiles (docs/deploy.md). From a clean clone:
#
#   scripts/package.sh                 # -> target/deb/firmware-host_<version>_<arch>.deb
#
# Options:
#   --out DIR        where the .deb goes (default: $CARGO_TARGET_DIR/deb or target/deb)
#   --bin-dir DIR    take firmware-host and groundctl from DIR instead of building them
#                    (the tests package their debug build so)
#   --revision N     the Debian revision (default 1): version <crate version>-N
#   --arch ARCH      the Debian architecture (default: dpkg --print-architecture); with
#                    --target TRIPLE, cargo cross-builds for it (docs/deploy.md, aarch64)
#   --target TRIPLE  cargo's --target, e.g. aarch64-unknown-linux-gnu
# Environment: STRIP, the strip for the target's binaries (default strip; for aarch64,
# aarch64-linux-gnu-strip); CARGO_BUILD_JOBS, cargo's parallel jobs (e.g. 1 on a shared machine).
# Prints the package's path as its last line.
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)

target_dir=${CARGO_TARGET_DIR:-$repo/target}
out=$target_dir/deb
bin_dir=""
revision=1
arch=""
triple=""
while [ $# -gt 0 ]; do
    case "$1" in
        --out) out=$2; shift 2 ;;
        --bin-dir) bin_dir=$2; shift 2 ;;
        --revision) revision=$2; shift 2 ;;
        --arch) arch=$2; shift 2 ;;
        --target) triple=$2; shift 2 ;;
        -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
        *) echo "package.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
strip=${STRIP:-strip}
for tool in dpkg-deb "$strip"; do
    command -v "$tool" >/dev/null || { echo "package.sh: $tool is missing (apt-get install dpkg-dev binutils)" >&2; exit 1; }
done
[ -n "$arch" ] || arch=$(dpkg --print-architecture)

crate_version=$(sed -n '/^\[workspace.package\]/,/^\[/s/^version *= *"\(.*\)"/\1/p' Cargo.toml)
version="$crate_version-$revision"

if [ -z "$bin_dir" ]; then
    if [ -n "$triple" ]; then
        cargo build --release --locked -p firmware-host -p ground-station --target "$triple"
        bin_dir=$target_dir/$triple/release
    else
        cargo build --release --locked -p firmware-host -p ground-station
        bin_dir=$target_dir/release
    fi
fi

# The commit the binaries say they were built from (build.rs), else git's (a cross build).
git_hash=$("$bin_dir/firmware-host" --version 2>/dev/null | sed -n 's/.*(\(.*\))$/\1/p')
[ -n "$git_hash" ] || git_hash=$(git rev-parse --short=7 HEAD 2>/dev/null || echo unknown)

stage=$out/stage/firmware-host_${version}_$arch
rm -rf "$stage"
mkdir -p "$stage/DEBIAN" "$stage/usr/bin" "$stage/lib/systemd/system" "$stage/lib/udev/rules.d" \
    "$stage/etc/firmware-host/onboard" "$stage/usr/share/doc/firmware-host"
for bin in firmware-host groundctl; do
    [ -x "$bin_dir/$bin" ] || { echo "package.sh: no $bin in $bin_dir" >&2; exit 1; }
    "$strip" --strip-unneeded -o "$stage/usr/bin/$bin" "$bin_dir/$bin"
    chmod 0755 "$stage/usr/bin/$bin"
done
install -m 0644 packaging/debian/firmware-host@.service "$stage/lib/systemd/system/"
install -m 0644 packaging/debian/60-firmware-host.rules "$stage/lib/udev/rules.d/"
install -m 0644 configs/rig.toml configs/gains.toml "$stage/etc/firmware-host/"
install -m 0644 configs/onboard/sim1.toml configs/onboard/sim2.toml configs/onboard/sim3.toml \
    "$stage/etc/firmware-host/onboard/"
install -m 0644 docs/deploy.md "$stage/usr/share/doc/firmware-host/"
for script in postinst prerm postrm; do
    install -m 0755 "packaging/debian/$script" "$stage/DEBIAN/"
done
(cd "$stage" && find etc -type f | sort | sed 's|^|/|') > "$stage/DEBIAN/conffiles"
installed_kb=$(du -sk --exclude=DEBIAN "$stage" | cut -f1)
cat > "$stage/DEBIAN/control" <<CONTROL
Package: firmware-host
Version: $version
Architecture: $arch
Maintainer: Formation-flying testbed <testbed@localhost>
Depends: libc6 (>= 2.36), libgcc-s1, passwd
Section: misc
Priority: optional
Installed-Size: $installed_kb
Description: on-board flight software of the air-bearing simulators ($git_hash)
 firmware-host (the 60 ms control loop, fly, check-config) and groundctl, with the
 systemd unit template firmware-host@<simulator>.service, the udev rule for the GPIO
 chip and serial ports, and the default rig, gains and on-board files under
 /etc/firmware-host. Built from commit $git_hash.
CONTROL
(cd "$stage" && find . -path ./DEBIAN -prune -o -type f -printf '%P\0' | sort -z | xargs -0 md5sum) > "$stage/DEBIAN/md5sums"
mkdir -p "$out"
deb=$out/firmware-host_${version}_$arch.deb
dpkg-deb --root-owner-group -Zxz -z1 --build "$stage" "$deb" >/dev/null
echo "$deb"
