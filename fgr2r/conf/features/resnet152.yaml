# The official ResNet-152 ImageNet features, converted once with
#   python -m fgr2r.features convert-tsv <root>/features/ResNet-152-imagenet.tsv <root>/features/ResNet-152-imagenet
kind: store
path: features/ResNet-152-imagenet   # relative to the data root
