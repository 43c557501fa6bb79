# Sharded dataset generation as a Kubernetes Indexed Job.
#
# 20 shards x 500 pairs = 10,000 pairs (the seed's dataset size), 4 pods at a time.
# Each pod renders shard JOB_COMPLETION_INDEX into the shared volume: offset = index x 500.
# Shards write only their own files, by atomic rename, so pods never collide; a pod that
# is killed and retried resumes its shard.  After the job: starnav data check /data --expect 10000
#
# Sizing (bench/bench_render.py, README "Benchmarks"): Cycles CPU at 512 px, 16 samples, on
# 2 cores takes about 0.5 s per image and peaks near 0.3 GiB, so a 500-pair shard needs about
# 2 CPU x 9 min; the requests below leave headroom.
apiVersion: batch/v1
kind: Job
metadata:
  name: starnav-generate
spec:
  completionMode: Indexed
  completions: 20
  parallelism: 4
  backoffLimitPerIndex: 3
  template:
    spec:
      restartPolicy: Never
      securityContext:
        runAsUser: 1000
        runAsGroup: 1000
        fsGroup: 1000
      containers:
        - name: generate
          image: starnav:latest
          command: ["python", "blender_gen/make.py", "--",
                    "--shard-index-from-env", "JOB_COMPLETION_INDEX",
                    "--shard-size", "500", "--total", "10000",
                    "--seed", "0", "--out", "/data"]
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: starnav-data   # ReadWriteMany (NFS, CephFS, EFS, Filestore, ...)
