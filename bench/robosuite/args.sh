# Sourced by the bench/robosuite scripts before anything else: their `--flag VALUE` parsing
# (bench_args) and the check that their inputs exist (require_files).
#   bench_args SPEC... -- "$@"
# Each SPEC names one flag: `name` (--name VALUE sets $name; dashes in the flag are underscores
# in the variable), `flag=var` (--flag VALUE sets $var) or `flag:var=value` (the switch --flag
# sets $var to value). The variables keep their defaults when a flag is absent; an unknown
# argument or a flag without its value exits 2 naming it and the flags the script takes.
bench_args() {
  local specs=() spec flag var value matched
  while [ $# -gt 0 ] && [ "$1" != "--" ]; do specs+=("$1"); shift; done
  [ $# -gt 0 ] && shift
  while [ $# -gt 0 ]; do
    matched=""
    for spec in "${specs[@]}"; do
      case "$spec" in
        *:*=*) flag="${spec%%:*}"; var="${spec#*:}"; value="${var#*=}"; var="${var%%=*}"
               if [ "$1" = "--$flag" ]; then printf -v "$var" '%s' "$value"; shift; matched=1; break; fi ;;
        *=*) flag="${spec%%=*}"; var="${spec#*=}" ;;
        *) flag="$spec"; var="${spec//-/_}" ;;
      esac
      if [ "$1" = "--$flag" ]; then
        [ $# -ge 2 ] || { echo "$1 needs a value" >&2; exit 2; }
        printf -v "$var" '%s' "$2"; shift 2; matched=1; break
      fi
    done
    if [ -z "$matched" ]; then
      local takes=()
      for spec in "${specs[@]}"; do spec="${spec%%=*}"; takes+=("--${spec%%:*}"); done
      echo "unknown argument $1 (this script takes ${takes[*]})" >&2; exit 2
    fi
  done
}

# require_files HINT FILE...: exits 1 naming the first FILE that does not exist, with HINT (what
# makes it; empty: nothing more said). Before common.sh, so a missing input is said before any
# install or build.
require_files() {
  local hint="$1" f
  shift
  for f in "$@"; do
    [ -e "$f" ] || { echo "missing $f${hint:+: $hint}" >&2; exit 1; }
  done
}
