# The fit before the shards of describe-job.yaml: a technique's learned state (DenseVLAD's
# vocabulary and whitening, an ONNX vlad pooling's), learned once into the shared artifact
# store; for a technique that learns nothing it only checks the parameters.
apiVersion: batch/v1
kind: Job
metadata:
  name: vpr-fit
spec:
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: fit
          image: vpr-toolkit:latest
          command:
            - vpr
            - describe
            - --dataset=/data/datasets/nordland
            - --side=ref
            - --technique=hog
            - --fit-only
          env:
            - name: VPR_ARTIFACTS
              value: /data/artifacts
            - name: VPR_MANIFESTS
              value: /opt/vpr/data-manifests
          volumeMounts:
            - name: vpr
              mountPath: /data
      volumes:
        - name: vpr
          persistentVolumeClaim:
            claimName: vpr
