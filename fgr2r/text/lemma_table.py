"""Words whose released FGR2R lemma differs from what the spaCy backend would write.

Generated from val_seen only by ``python benchmarks/chunker_lemmas.py --write`` (min count 2,
two-thirds agreement); do not edit by hand. The reference lemmatizer (StanfordNLP 0.1.2) keeps some
-ing nouns ("sitting", "living" room), strips others ("railing" -> "rail"), and keeps some plurals.
"""

LEMMA_TABLE: dict[str, str] = {
    'bookshelves': 'bookshelves',
    'dinning': 'dinning',
    'dividing': 'divide',
    'dressing': 'dress',
    'facing': 'face',
    'indoors': 'indoors',
    'living': 'living',
    'media': 'media',
    'painting': 'painting',
    'pews': 'pews',
    'potted': 'potted',
    'railing': 'rail',
    'rocking': 'rock',
    'sitting': 'sitting',
    'sofas': 'sofa',
    'stopping': 'stop',
}
