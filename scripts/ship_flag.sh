# Sourced by the training scripts (`. scripts/ship_flag.sh NAME "$@"`): their one option,
# --ship, which copies what they made over the shipped checkpoint. Sets SHIP=0 or 1.
SHIP=0
case "${2:-}" in
  "") ;;
  --ship) SHIP=1 ;;
  *) echo "$1: unknown option ${2} (the only one is --ship)" >&2; exit 2 ;;
esac
