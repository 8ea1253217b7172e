# One phase of the AEGIS protocol as a Kubernetes Indexed Job: pod i of N runs
# shard i/N (aegis reads JOB_COMPLETION_INDEX and AEGIS_SHARD_COUNT) in its own
# directory /data/run/shards/i on a shared volume; merge-job.yaml combines them.
# Set PHASE to pilot, collect, "main --stage 1" or "main --stage 2", and keep
# completions, parallelism and AEGIS_SHARD_COUNT equal.
#   kubectl apply -f deploy/k8s/phase-job.yaml && kubectl wait --for=condition=complete job/aegis-phase
apiVersion: batch/v1
kind: Job
metadata:
  name: aegis-phase
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimitPerIndex: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: aegis
          image: ghcr.io/aegis-robotics/aegis:latest
          env:
            - name: AEGIS_SHARD_COUNT
              value: "8"
            - name: PHASE
              value: "pilot"
          command: ["/bin/bash", "-c"]
          args:
            - |
              set -euo pipefail
              shard=/data/run/shards/$JOB_COMPLETION_INDEX
              case "$PHASE" in *"--stage 2"*) with_main=yes;; *) with_main="";; esac
              /opt/aegis/deploy/prepare-shard.sh /data/run "$shard" $with_main
              aegis $PHASE --run "$shard" --threads 2 --quiet
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {memory: 4Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: aegis-data
