# The merge after describe-job.yaml: every shard's record checked against the others
# (technique, fingerprint and learned checksums, dataset, side, count), then the rows joined.
apiVersion: batch/v1
kind: Job
metadata:
  name: vpr-merge
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: vpr-toolkit:latest
          command:
            - vpr
            - index
            - merge
            - /data/shards/nordland-hog-ref
            - --out=/data/descriptors/nordland-hog-ref.npy
          volumeMounts:
            - name: vpr
              mountPath: /data
      volumes:
        - name: vpr
          persistentVolumeClaim:
            claimName: vpr
