# Sourced by the run scripts. finished DIR: DIR's last checkpoint is at its run's iterations.
finished() {
  [ -f "$1/checkpoints/last.pt" ] && [ -f "$1/config.yaml" ] || return 1
  python -c "import sys, torch, yaml; c = torch.load(sys.argv[1], map_location='cpu', weights_only=True); \
sys.exit(c['iteration'] != yaml.safe_load(open(sys.argv[2]))['iterations'])" "$1/checkpoints/last.pt" "$1/config.yaml"
}
