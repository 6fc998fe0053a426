#!/usr/bin/env bash
# Checks that the Dockerfile's build stage copies everything the build needs (issue 9, point 6),
# without a Docker engine.
#
# Reads the `COPY` instructions of the build stage (the stage named `build`; those with
# `--from=` copy from another stage and are skipped), copies exactly those paths of the build
# context, minus what `.dockerignore` excludes, into a temporary directory laid out as the
# stage's WORKDIR, and there runs
#
#     cargo metadata --locked --offline --format-version 1 --filter-platform <host>
#
# which fails when a workspace member, a target's source or a manifest (or the lock file) is
# missing. (`--filter-platform` because without it cargo wants the sources of every platform's
# dependencies, e.g. Windows-only crates, which a Linux build never downloads; with it, the
# dependencies `cargo fetch --target <host>` or any build has put in the cache suffice.) Cargo
# metadata silently drops a declared `[[bench]]` whose file is missing, where `cargo build`
# refuses the manifest, so the check also runs `cargo fetch --locked --offline --target <host>`,
# which parses the manifests as a build does. It then checks that every `include_str!`/`include_bytes!` in the copied
# Rust sources names a copied file (the web page is embedded that way; cargo metadata cannot see
# it). Exits 0 when all holds, 1 with the reason otherwise.
#
# Usage: .ci/dockerfile-check.sh [DOCKERFILE]    (default: Dockerfile at the repository root)
# The build context is the repository root. Needs bash, cargo and rustc, with the host's
# dependencies already in cargo's cache (the check is offline: .ci/run runs
# `cargo fetch --locked --target <host>` first), and coreutils. `.dockerignore` exception lines (`!pattern`)
# are not supported and make the check fail.
set -euo pipefail
shopt -s nullglob dotglob globstar extglob

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
context=$(dirname "$here")
dockerfile=${1:-$context/Dockerfile}
stage_name=build

fail() {
  echo "dockerfile-check: $*" >&2
  exit 1
}

[ -f "$dockerfile" ] || fail "no Dockerfile at $dockerfile"

tmp=$(mktemp -d "${TMPDIR:-/tmp}/dockerfile-check.XXXXXX")
trap 'rm -rf "$tmp"' EXIT
staged="$tmp/context"  # the copied sources at their context paths, before .dockerignore
image="$tmp/image"     # the build stage's file system
mkdir -p "$staged" "$image"

# --- the build stage's instructions, continuation lines joined ---------------------------------
instructions=()
line=""
while IFS= read -r raw || [ -n "$raw" ]; do
  raw=${raw%$'\r'}
  if [ -z "$line" ] && [[ $raw =~ ^[[:space:]]*(#|$) ]]; then
    continue
  fi
  if [[ $raw =~ \\[[:space:]]*$ ]]; then
    line+="${raw%\\*} "
    continue
  fi
  instructions+=("$line$raw")
  line=""
done <"$dockerfile"

in_stage=false
found_stage=false
workdir=/
copies=()
for ins in "${instructions[@]}"; do
  read -r keyword rest <<<"$ins"
  case ${keyword^^} in
    FROM)
      in_stage=false
      if [[ ${rest,,} =~ [[:space:]]as[[:space:]]+$stage_name([[:space:]]|$) ]]; then
        in_stage=true
        found_stage=true
        workdir=/
      fi
      ;;
    WORKDIR)
      if $in_stage; then
        case $rest in
          /*) workdir=$rest ;;
          *) workdir="${workdir%/}/$rest" ;;
        esac
      fi
      ;;
    COPY | ADD)
      $in_stage && copies+=("$workdir|${keyword^^}|$rest")
      ;;
  esac
done
$found_stage || fail "no stage named '$stage_name' in $dockerfile"
[ ${#copies[@]} -gt 0 ] || fail "the '$stage_name' stage copies nothing"

# --- stage the copied context paths -------------------------------------------------------------
sources_of=()  # per COPY: "dest|src1 src2 …" (context-relative sources, after globbing)
for entry in "${copies[@]}"; do
  IFS='|' read -r wd keyword args <<<"$entry"
  [ "$keyword" = COPY ] || fail "ADD is not supported by this check: $args"
  words=()
  if [[ $args =~ ^[[:space:]]*(--[^[:space:]]+[[:space:]]+)*\[ ]]; then
    json=${args#*[}
    json=${json%]*}
    IFS=',' read -ra parts <<<"$json"
    for p in "${parts[@]}"; do
      p=${p#"${p%%[![:space:]]*}"}
      p=${p%"${p##*[![:space:]]}"}
      p=${p#\"}
      p=${p%\"}
      words+=("$p")
    done
  else
    read -ra all <<<"$args"
    for w in "${all[@]}"; do
      case $w in
        --from=*) words=(); continue 2 ;;
        --*) ;;
        *) words+=("$w") ;;
      esac
    done
  fi
  if [[ $args == *--from=* ]]; then
    continue
  fi
  [ ${#words[@]} -ge 2 ] || fail "COPY needs a source and a destination: COPY $args"
  dest=${words[-1]}
  case $dest in
    /*) ;;
    *) dest="${wd%/}/$dest" ;;
  esac
  srcs=()
  for pattern in "${words[@]:0:${#words[@]}-1}"; do
    pattern=${pattern#./}
    pattern=${pattern#/}
    matches=()
    pushd "$context" >/dev/null
    # shellcheck disable=SC2206  # globbing is the point
    matches=($pattern)
    popd >/dev/null
    [ ${#matches[@]} -gt 0 ] || fail "COPY source '$pattern' matches nothing in the build context"
    for m in "${matches[@]}"; do
      m=${m%/}
      mkdir -p "$staged/$(dirname "$m")"
      cp -a "$context/$m" "$staged/$m"
      srcs+=("$m")
    done
  done
  sources_of+=("$dest|${srcs[*]}")
done

# --- .dockerignore: remove what the build context would not contain ---------------------------
if [ -f "$context/.dockerignore" ]; then
  while IFS= read -r pattern || [ -n "$pattern" ]; do
    pattern=${pattern%$'\r'}
    [[ $pattern =~ ^[[:space:]]*(#|$) ]] && continue
    [[ $pattern == '!'* ]] && fail ".dockerignore exceptions (!$pattern) are not supported"
    pattern=${pattern#/}
    pattern=${pattern%/}
    pushd "$staged" >/dev/null
    # shellcheck disable=SC2206
    hits=($pattern)
    popd >/dev/null
    for h in "${hits[@]}"; do
      rm -rf "${staged:?}/$h"
    done
  done <"$context/.dockerignore"
fi

# --- lay the staged paths out as the COPY instructions do ---------------------------------------
for entry in "${sources_of[@]}"; do
  dest=${entry%%|*}
  read -ra srcs <<<"${entry#*|}"
  for s in "${srcs[@]}"; do
    [ -e "$staged/$s" ] || continue # excluded by .dockerignore
    if [ -d "$staged/$s" ]; then
      # a directory's contents go into the destination
      mkdir -p "$image$dest"
      cp -a "$staged/$s/." "$image$dest/"
    elif [[ $dest == */ ]] || [ ${#srcs[@]} -gt 1 ]; then
      mkdir -p "$image$dest"
      cp -a "$staged/$s" "$image${dest%/}/"
    else
      mkdir -p "$(dirname "$image$dest")"
      cp -a "$staged/$s" "$image$dest"
    fi
  done
done

# --- the checks -----------------------------------------------------------------------------------
build_dir=$image$workdir
[ -f "$build_dir/Cargo.toml" ] || fail "the build stage has no Cargo.toml in its WORKDIR $workdir"
host=$(rustc -vV | sed -n 's/^host: //p')
[ -n "$host" ] || fail "cannot read the host triple from rustc -vV"
if ! (cd "$build_dir" && cargo metadata --locked --offline --format-version 1 \
  --filter-platform "$host" >/dev/null); then
  fail "cargo metadata fails on the files the build stage copies (a member, target or manifest is missing); copied: $(cd "$build_dir" && find . -maxdepth 2 -not -path . | sort | tr '\n' ' ')"
fi
if ! (cd "$build_dir" && cargo fetch --locked --offline --target "$host" >/dev/null); then
  fail "cargo refuses the manifests as copied by the build stage (a declared bench or other target is missing); copied: $(cd "$build_dir" && find . -maxdepth 2 -not -path . | sort | tr '\n' ' ')"
fi
missing=0
while IFS= read -r -d '' rs; do
  while IFS= read -r target; do
    if [ ! -e "$(dirname "$rs")/$target" ]; then
      echo "dockerfile-check: ${rs#"$build_dir"/} includes $target, which the build stage does not copy" >&2
      missing=1
    fi
  done < <(grep -oE 'include_(str|bytes)!\("[^"]+"\)' "$rs" | sed -E 's/^include_(str|bytes)!\("([^"]+)"\)$/\2/')
done < <(find "$build_dir" -name '*.rs' -print0)
[ "$missing" -eq 0 ] || exit 1
echo "dockerfile-check: the build stage of ${dockerfile#"$context"/} copies every workspace member, bench, manifest and embedded file"
