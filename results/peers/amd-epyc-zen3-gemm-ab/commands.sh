#!/usr/bin/env bash
# gemm_ab.sh ROUNDS: bench sac --threads 2 under each f32 library, rotating order each round.
# The release build of c020b42, on the machine of ../amd-epyc-zen3-c020b42-machine.txt, the grid stopped.
libs=(mkl rust-gemm onednn)
for r in $(seq 0 $(($1-1))); do
  for i in 0 1 2; do
    lib=${libs[$(( (r+i) % 3 ))]}
    SELFTRANSFER_GEMM=$lib selftransfer bench sac --threads 2 --precision f32 2>/dev/null | grep '^{' | tail -1 | python3 -c "import json,sys; j=json.loads(sys.stdin.read()); j['round']=$r; j['lib_env']='$lib'; print(json.dumps(j))" >> sac2.jsonl
  done
done
