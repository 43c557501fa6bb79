# Multi-GPU training with torchrun on one node (4 GPUs), reading the generated dataset.
#
# DistributedDataParallel: every process trains on its 1/4 of each epoch; the effective
# batch is --batch-size x 4 = 48; the learning rate is not scaled (README "Training at scale").
# Rank 0 alone writes checkpoints, metrics and plots into /data/runs/seed-full.
# Multi-node: run one such pod per node with --nnodes N --node-rank R and a shared
# --rdzv-endpoint, or use a Kubeflow PyTorchJob, which sets those for you.
apiVersion: batch/v1
kind: Job
metadata:
  name: starnav-train
spec:
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      securityContext:
        runAsUser: 1000
        runAsGroup: 1000
        fsGroup: 1000
      containers:
        - name: train
          image: starnav:latest
          command: ["torchrun", "--standalone", "--nproc-per-node", "4", "-m", "trainer",
                    "/data", "--out", "/data/runs/seed-full", "--arch", "resnet50",
                    "--epochs", "50", "--batch-size", "12", "--workers", "4"]
          resources:
            requests: {cpu: "16", memory: 64Gi, nvidia.com/gpu: 4}
            limits: {nvidia.com/gpu: 4}
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: shm, mountPath: /dev/shm}
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: starnav-data
        - name: shm
          emptyDir: {medium: Memory, sizeLimit: 16Gi}
