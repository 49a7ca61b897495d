# python -m fgr2r.speak train [features=objects|resnet152|random] [seed=N] [key=value ...]
# The speaker (instruction generator, EnvDrop's: airsplay/R2R-EnvDrop speaker.py), trained with teacher
# forcing on R2R train and selected on BLEU-4. Every key is documented; units in brackets. The
# config is derived once (fgr2r.train.speaker.derive_speaker) and then frozen.
defaults:
  - data: default          # data.root, data.source (real | synthetic | auto), data.train_split, data.max_train_episodes
  - features: objects      # the same view features as the followers
  - _self_

seed: 1                    # python, numpy and torch generators are all seeded from it
device: auto               # auto (cuda when available, else cpu) | cpu | cuda | cuda:N
threads: null              # torch CPU threads (null: torch's default)
iterations: null           # training updates; null: official.iterations on real data, synthetic.iterations on the synthetic world
batch_size: null           # instructions per update; null: official / synthetic batch_size
eval_every: null           # BLEU evaluation every N iterations; null: official / synthetic eval_every
official:                  # the schedule on the real R2R data (EnvDrop's run/speaker.bash)
  iterations: 80000
  batch_size: 64
  eval_every: 2000         # our choice (the fact sheet gives no evaluation interval)
  lr: 1.0e-4
synthetic:                 # the small default on the synthetic world (a few minutes on 2 CPU cores)
  iterations: 400
  batch_size: 32
  eval_every: null         # null: iterations / 4
  lr: 1.0e-3               # 400 updates at 1e-4 leave BLEU near 0 on the synthetic world
eval_splits: [val_seen, val_unseen]
select_split: val_unseen   # best_<split>_bleu.pt is kept on this split's BLEU-4 (official: val unseen)
max_eval_paths: null       # evaluate the first N paths of each split (debugging); null: all
vocab_min_count: 5         # the vocabulary: R2R train words with at least this count (official 5)
log_every: 50              # iterations between loss logs
run_dir: null              # null: a new folder runs/<world>/speaker-seed<seed>-<time stamp> (fgr2r.train.runs)
tensorboard: true
progress: true             # tqdm bars

speaker:                   # fgr2r.models.speaker.SpeakerConfig (official EnvDrop values)
  word_embedding: 256      # word embedding size
  hidden: 512              # decoder LSTM and path-context size (each encoder bi-LSTM: hidden/2 per direction)
  dropout: 0.6             # on the encoder LSTM outputs, the word embeddings and the decoder outputs
  feature_dropout: 0.3     # element-wise, on the visual channels of every view (not the angles)
  angle_repeat: 32         # 4 x 32 = 128 angle features
  angle_layout: interleaved  # interleaved [sin h, cos h, sin e, cos e] x 32 (EnvDrop) | blocks (Speaker-Follower)
  max_length: 80           # training instruction positions, <BOS> and <EOS> included
  max_decode: 120          # greedy decoding: at most this many tokens, the final <EOS> included
  arch: envdrop            # the network: envdrop (above) | speaker_follower (Fried et al. 2018: LSTMCell path encoder with visual attention, word size 300, dropout 0.5, no feature dropout, blocks)
  padding: read            # read: the bi-LSTMs run over the whole batch, a shorter path's padding (zero actions, its
                           # last panorama repeated) included, as officially | packed: each path over its own steps

optimizer:                 # Adam
  lr: null                 # null: official.lr on real data, synthetic.lr on the synthetic world
  weight_decay: 0.0
  grad_clip: 40.0          # gradient-norm clip; null or 0: none
