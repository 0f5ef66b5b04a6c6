# Sourced by the deploy scripts: `task_config TASK` prints configs/<task>.toml for a task name or
# gymnasium id, or fails with a message listing the known tasks.
task_config() {
  local t="$1"
  case "$t" in
    FetchReach-v4) t=fetch-reach ;; FetchPush-v4) t=fetch-push ;;
    FetchPickAndPlace-v4) t=fetch-pick-and-place ;; FetchSlide-v4) t=fetch-slide ;;
    HandReach-v3) t=hand-reach ;;
  esac
  if [ ! -f "configs/$t.toml" ]; then
    echo "unknown task $1: no configs/$t.toml (tasks: $(cd configs && ls -- *.toml | sed "s/\.toml//" | tr "\n" " "))" >&2
    return 1
  fi
  echo "configs/$t.toml"
}
