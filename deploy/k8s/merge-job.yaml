# Merges /data/run/shards/* into /data/run after phase-job.yaml completed.
# It refuses shards that ran another configuration or plan.
apiVersion: batch/v1
kind: Job
metadata:
  name: aegis-merge
spec:
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: aegis
          image: ghcr.io/aegis-robotics/aegis:latest
          command: ["/bin/bash", "-c", "aegis merge --out /data/run /data/run/shards/*"]
          resources:
            requests: {cpu: "1", memory: 4Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: aegis-data
