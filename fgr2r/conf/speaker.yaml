# python -m fgr2r.speak train [features=objects|resnet152|random] [seed=N] [key=value ...]
# The speaker (instruction generator, EnvDrop's: airsplay/R2R-EnvDrop speaker.py), trained with teacher
# forcing on R2R train and selected on BLEU-4. The run's options are declared in fgr2r/conf/schema.py
# (SpeakerRunOptions); the network's values are here, units in brackets. The config is derived once
# (fgr2r.train.speaker.derive_speaker) and then frozen.
defaults:
  - data: default          # data.root, data.source (real | synthetic | auto), data.train_split, data.max_train_episodes
  - features: objects      # the same view features as the followers
  - /schema/speaker@_here_ # fgr2r.conf.schema.SpeakerRunOptions: seed, ..., official.*, synthetic.*, optimizer.*
  - _self_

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

