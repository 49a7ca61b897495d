# Object + geometry view features from objects/ and connectivity/ (fgr2r.data.object_features).
kind: objects
path: null                 # a built store; null: build into the cache on first use (a few seconds)
min_count: 15
num_buckets: 8
