# The README's robustness campaign (maze, window and over_under × the six conditions of
# docs/cluster/robustness_cases.json × 10 seeds, 1 mm mocap noise so that seeds differ) as a
# Kubernetes Indexed Job: pod i flies shard i of 16 (JOB_COMPLETION_INDEX, set by the Job
# controller; the count from QUADPILOT_SHARD_COUNT, which must equal `completions`), then a merge
# Job puts the shards together into the tables one machine would write.
#
# The image needs quadpilot on PATH and this repository (its missions/ and docs/cluster/) at
# /quadpilot; the shards and the merged tables go to a ReadWriteMany volume (claim qp-results).
#
#     kubectl apply -f docs/cluster/k8s_robustness.yaml -l step=shards
#     kubectl wait --for=condition=complete --timeout=2h job/qp-robustness
#     kubectl apply -f docs/cluster/k8s_robustness.yaml -l step=merge
#     kubectl logs -f job/qp-robustness-merge        # the table; batch.{csv,md} on the volume
#
# A shard whose runs failed still completes (quadpilot exits 1 for a failed run: the pod maps it
# to 0, so that the merged table is where failures show); bad input (exit 2) fails the pod.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: qp-results
  labels: {app: quadpilot, step: shards}
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 1Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: qp-robustness
  labels: {app: quadpilot, step: shards}
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 8
  backoffLimit: 4
  template:
    metadata:
      labels: {app: quadpilot}
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: quadpilot:latest
          workingDir: /quadpilot
          env:
            - name: QUADPILOT_SHARD_COUNT
              value: "16"
          command: ["/bin/sh", "-c"]
          args:
            - >-
              quadpilot batch missions/maze.json missions/window.json missions/over_under.json
              --cases docs/cluster/robustness_cases.json --seeds 10 --mocap-noise-mm 1 --jobs 2 -q
              --out /results/robustness/shard-$JOB_COMPLETION_INDEX;
              rc=$?; [ "$rc" -le 1 ]
          resources:
            requests: {cpu: "2", memory: 512Mi}
          volumeMounts:
            - {name: results, mountPath: /results}
      volumes:
        - name: results
          persistentVolumeClaim: {claimName: qp-results}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: qp-robustness-merge
  labels: {app: quadpilot, step: merge}
spec:
  backoffLimit: 0
  template:
    metadata:
      labels: {app: quadpilot}
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: quadpilot:latest
          workingDir: /quadpilot
          command: ["/bin/sh", "-c"]
          args:
            - quadpilot merge /results/robustness/shard-* --out /results/robustness
          volumeMounts:
            - {name: results, mountPath: /results}
      volumes:
        - name: results
          persistentVolumeClaim: {claimName: qp-results}
