# Speaker-Follower follower (Fried et al. 2018), official hyperparameters (ronghanghu/speaker_follower tasks/R2R train.py, model.py).
name: speaker_follower
params:                   # fgr2r.agents.speaker_follower.SpeakerFollowerConfig
  word_embedding: 300      # word embedding size (the GloVe size)
  hidden: 512              # LSTM size (encoder and decoder)
  attention: 256           # common size of the visual attention's query (h_{t-1}) and keys (36 views)
  scoring: 256             # common size of h_tilde and the candidates in the element-wise-product scoring
  max_length: 80           # instruction positions (reversed words + <EOS>)
  max_steps: 10            # decoding steps (panoramic moves)
  dropout: 0.5             # on the context, the LSTM input and h_t (and learned word embeddings)
  angle_repeat: 32         # 4 x 32 angle features (sin h, cos h, sin e, cos e blocks)
  glove_path: null         # GloVe text file (word v_1 .. v_300 a line): loads the vocabulary's rows, frozen; null = learned
  heading: view            # angles relative to the heading of the view the agent faces (official: discretised views) | exact (the environment's exact heading)
synthetic_params:        # on the synthetic world (data.synthetic_sizes=small): a quarter of the sizes
  hidden: 128
  attention: 64
  scoring: 64
batch_size: 100
iterations: 20000          # the official schedule without augmentation
eval_every: 100            # the official evaluation interval (iterations)
recipe: imitation          # fgr2r.train.recipes: one rollout, imitation losses
feedback: sample           # student forcing
eval_feedback: argmax
optimizer:
  name: adam
  lr: 1.0e-4
  weight_decay: 5.0e-4     # frozen GloVe rows get no gradient, so no decay either
  grad_clip: null
