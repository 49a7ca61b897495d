# Seq2Seq (Anderson et al. 2018), official hyperparameters (Matterport3DSimulator tasks/R2R/train.py).
name: seq2seq
params:                   # fgr2r.agents.seq2seq.Seq2SeqConfig
  word_embedding: 256
  action_embedding: 32
  hidden: 512              # LSTM size
  max_length: 80           # instruction positions
  max_steps: 20            # low-level actions
  dropout: 0.5
  bidirectional: false
synthetic_params:        # on the synthetic world (data.synthetic_sizes=small): a quarter of the sizes
  word_embedding: 64
  hidden: 128
batch_size: 100
iterations: 20000          # student forcing schedule
eval_every: 1000
recipe: imitation          # fgr2r.train.recipes: one rollout, imitation losses
feedback: sample
eval_feedback: argmax
optimizer:
  name: adam
  lr: 1.0e-4
  weight_decay: 5.0e-4
  grad_clip: null
