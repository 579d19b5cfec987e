# Sourced by scripts/gpu_check.sh and scripts/gpu_train_tiny.sh (not run on its own): the shared set-up of a GPU run.
# Needs HERE (repository root), PY (python), OUT (output directory) and optionally WHEELS (a folder of wheels).
mkdir -p "$OUT"
if [ -n "${WHEELS:-}" ]; then
  "$PY" -m pip install --no-index --no-deps "$WHEELS"/*.whl >"$OUT/pip_install.log" 2>&1 \
    || { echo "error: installing the wheels from $WHEELS failed (see $OUT/pip_install.log)" >&2; exit 2; }
fi
# the checkout's sources win over an installed wheel of an older commit
export PYTHONPATH="$HERE/src${PYTHONPATH:+:$PYTHONPATH}"
export OMP_WAIT_POLICY=PASSIVE
