#!/usr/bin/env bash
# Installs the texture packages that photographic datasets (`sd360 synth --textures`) are rendered
# from, into a cache outside git (default .cache/assets, or $SD360_ASSETS). Idempotent.
#
# The Debian packages are fetched with `apt-get download` and unpacked with `dpkg-deb -x`: nothing
# is installed into the system, so neither Java (Sweet Home 3D) nor the games come along. Tests
# never need these; only rendering training and evaluation data does.
#
# Layout:
#   train/      surfaces for training      sweethome3d (its texture catalogue), openarena-081-textures
#   pictures/   posters, rugs, window views mate-backgrounds, gnome-backgrounds
#   heldout/    surfaces never trained on  nexuiz-textures
#   heldout-pictures/                      plasma-workspace-wallpapers
#   furniture/  furniture catalogues       sweethome3d-furniture (.sh3f)
# Licences (each package's /usr/share/doc/<pkg>/copyright is kept beside it): sweethome3d GPL-2+;
# openarena-081-textures GPL-2+; nexuiz-textures GPL-2+; mate-backgrounds GPL-2+ and
# CC-BY-SA-4.0; gnome-backgrounds CC-BY-SA-3.0/2.0 and CC-BY-2.0; plasma-workspace-wallpapers
# GPL-2+; sweethome3d-furniture CC-BY-3.0 and CC0.
set -euo pipefail
cd "$(dirname "$0")/.."
dest=${SD360_ASSETS:-.cache/assets}
mkdir -p "$dest/debs"

declare -A role=(
  [sweethome3d]=train
  [openarena-081-textures]=train
  [mate-backgrounds]=pictures
  [gnome-backgrounds]=pictures
  [nexuiz-textures]=heldout
  [plasma-workspace-wallpapers]=heldout-pictures
  [sweethome3d-furniture]=furniture
)

missing=()
for pkg in "${!role[@]}"; do
  ls "$dest"/debs/"${pkg}"_*.deb >/dev/null 2>&1 || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "assets: downloading ${missing[*]}"
  [ -n "$(ls /var/lib/apt/lists/ 2>/dev/null | grep -v lock)" ] || apt-get update -q
  # apt's sandbox user cannot write into a root-owned cache; the download itself is the same.
  (cd "$dest/debs" && apt-get download -q "${missing[@]}" 2>&1 | grep -v "unsandboxed" || true)
  for pkg in "${missing[@]}"; do
    ls "$dest"/debs/"${pkg}"_*.deb >/dev/null 2>&1 || { echo "assets: $pkg did not download" >&2; exit 1; }
  done
fi

for pkg in "${!role[@]}"; do
  out="$dest/${role[$pkg]}/$pkg"
  [ -f "$out/.unpacked" ] && continue
  rm -rf "$out" "$dest/x/$pkg"
  mkdir -p "$out" "$dest/x/$pkg"
  dpkg-deb -x "$dest"/debs/"${pkg}"_*.deb "$dest/x/$pkg"
  cp "$dest/x/$pkg/usr/share/doc/$pkg/copyright" "$out/copyright"
  case "$pkg" in
    sweethome3d)
      # Only the texture catalogue of the application's jar; the rest are icons and classes.
      python3 - "$dest/x/$pkg/usr/share/sweethome3d/sweethome3d.jar" "$out" <<'EOF'
import sys, zipfile, os
jar, out = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(jar) as z:
    for n in z.namelist():
        if "/resources/textures/" in n and n.lower().endswith((".jpg", ".png")):
            with open(os.path.join(out, os.path.basename(n)), "wb") as f:
                f.write(z.read(n))
EOF
      ;;
    plasma-workspace-wallpapers)
      # One image per wallpaper: its preview (the full sizes repeat it at up to 5120x2880).
      for shot in "$dest/x/$pkg"/usr/share/wallpapers/*/contents/screenshot.png; do
        name=$(basename "$(dirname "$(dirname "$shot")")")
        mv "$shot" "$out/$name.png"
      done
      ;;
    *)
      rm -rf "$dest/x/$pkg/usr/share/doc"
      mv "$dest/x/$pkg/usr/share" "$out/share"
      ;;
  esac
  rm -rf "$dest/x/$pkg"
  touch "$out/.unpacked"
  echo "assets: $pkg -> $out ($(find "$out" -type f -not -name copyright -not -name .unpacked | wc -l) files)"
done
echo "assets: in $dest (train, pictures, heldout, heldout-pictures, furniture)"
