# A Kubernetes Indexed Job of `vpr describe` shards: one pod per shard, its index in
# JOB_COMPLETION_INDEX (see ../describe-shard.sh). Run fit-job.yaml first (a technique that
# learns is fitted once, into the shared artifact store), this once it has succeeded, and
# merge-job.yaml once this has.
#
#   kubectl apply -f deploy/kubernetes/describe-job.yaml
#   kubectl wait --for=condition=complete job/vpr-describe --timeout=24h
#
# The image needs `vpr` on PATH and the deploy folder at /opt/vpr/deploy; the volume `vpr`
# (a ReadWriteMany claim) holds the dataset, the artifact store and the shards. A pod that is
# evicted or fails is started again with the same index and resumes from its finished parts.
apiVersion: batch/v1
kind: Job
metadata:
  name: vpr-describe
spec:
  completionMode: Indexed
  completions: 7
  parallelism: 7
  backoffLimitPerIndex: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: describe
          image: vpr-toolkit:latest
          command: ["sh", "/opt/vpr/deploy/describe-shard.sh"]
          env:
            - name: VPR_SHARD_COUNT
              value: "7" # = completions
            - name: VPR_DATASET
              value: /data/datasets/nordland
            - name: VPR_SIDE
              value: ref
            - name: VPR_TECHNIQUE
              value: hog
            - name: VPR_SHARDS_DIR
              value: /data/shards/nordland-hog-ref
            - name: VPR_ARTIFACTS
              value: /data/artifacts
            - name: VPR_MANIFESTS
              value: /opt/vpr/data-manifests
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
          volumeMounts:
            - name: vpr
              mountPath: /data
      volumes:
        - name: vpr
          persistentVolumeClaim:
            claimName: vpr
