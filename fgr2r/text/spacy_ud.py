"""spaCy (ClearNLP-style) parses -> UD words, as the chunker expects them.

spaCy's English pipelines label and attach in the ClearNLP scheme; the chunking rules
(:mod:`fgr2r.text.chunker`) test UD relations as exact strings and rely on UD attachment. The
reference output (the released FGR2R chunks) comes from StanfordNLP 0.1.2 parses, so the adapter
aims at what *that* parser produced on navigation instructions, not only at textbook UD. It works
on plain :class:`SpacyToken` records (tests need no spaCy); :func:`doc_tokens` reads a ``Doc``.

The steps, in the order they run (what each one buys on val_seen, 1020 instructions, when it alone
is left out: exact chunking match / boundary F1; all tuning on val_seen only):

1. **Whitespace tokens** are dropped, their dependents moved to their head.
2. **Imperative root** (-5.4 pts / -0.012). en_core_web_sm is weak on imperatives: "Turn left
   and ..." comes out as Turn/nsubj <- left/ROOT, "Exit study" as a compound noun, "Exit the
   bedroom, cross ..." as an advcl of "cross". A sentence-initial navigation verb (a fixed list of
   34, after an optional "then"/"and"/"now"...) becomes the root; the old root becomes its advmod
   (left, right, around, an adverb or adjective), its conj (a verb after a comma or "and"), its
   xcomp (a verb right after it), or its object (a noun); the old root's clause-level dependents
   (conj, cc, punct, parataxis, dep) move to the new root.
2b. **Imperative after an opening prepositional phrase** (runs before step 2; +0.0004 F1 when added,
   exact unchanged). "At the top turn left and walk ...", "At the end turn left and enter ...":
   spaCy reads the verb as the preposition's object ("the top turn"), the root being the
   preposition or the "left" after the verb. UD roots the sentence at the verb, the noun phrase
   being its ``obl``.
2c. **Nominal npadvmod** (runs before step 2; +0.4 pts exact / +0.0005 F1 when added). "Exit the
   room then ...", "Go down three steps then ...": spaCy labels the verb's noun ``npadvmod``
   (UD ``obl:npmod``, which the chunker does not count as an argument, so "exit the room" became a
   lone action). The reference parser made these arguments: a noun with a determiner is the
   ``obj`` ("exit the room"), any other noun an ``obl`` ("three steps").
2d. **Imperative under a conjoined left/right** (runs right after step 2; +0.0001 F1 when added,
   exact unchanged). "Go through the door, look left and enter the bedroom": mid-sentence, spaCy
   makes the imperative the subject or auxiliary of the "left"/"right" after it, which it
   conjoins to the clause before. As for a sentence-initial one (step 2), the verb heads the
   conjunct and the left/right becomes its advmod.
3. **Bare left/right** (-2.5 / -0.006). "turn left" with "left" tagged VBN/VBD and attached as
   acl, advcl, xcomp: a left/right with no determiner right after a verb becomes that verb's
   advmod (the chunker's "lone action phrase" test looks for advmod/xcomp). Also when spaCy made it
   a conj with no "and" of its own ("walk left again down the hall", +0.2 pts / +0.0004 when
   added).
3b. **Imperative conjunct of a noun** (runs before step 4; +0.3 pts exact / +0.0008 F1 when added).
   "Turn to your left and exit the door", "Walk to the left of the wall and stop": spaCy
   coordinates the base-form verb with the noun before "and". UD coordinates like with like: the
   verb moves up to the nearest verb above that noun (a clause conjunct).
4. **Imperative conjunct of a subordinate clause** (-0.6 / -0.001). "Turn left when you see an
   opening and walk through ...": spaCy coordinates "walk" with "see"; the reference parser mostly
   with the main clause. A base-form navigation verb conjoined to a finite advcl/relcl/acl/ccomp/
   xcomp verb moves up to the nearest main-clause verb (root, conj or dep).
4b. **Bare imperative xcomp** (runs before step 5; +0.4 pts exact / +0.0010 F1 when added). "Exit
   bedroom, turn left and stop", "Exit the room then go straight": spaCy makes the second
   imperative an ``xcomp`` of the first. UD's xcomp is an open complement ("keep going", "start to
   walk"); a base-form navigation verb with no "to", after the head's own words, under a head that
   takes no such complement (keep, start, continue, try, ...), is a clause of its own: it is
   treated as a ``dep`` clause (step 5): a conj after a comma or "then", a parataxis after no
   connective.
4c. **"passed" for "past"** (runs before step 4b; +0.4 pts exact / +0.0014 F1 when added). "Turn
   around and walk passed the counter", "Go down the hallway passed the stairs": a misspelt "past"
   that spaCy reads as a verb clause (conj, dep, xcomp). Right after its verb it is that verb's
   ``xcomp`` (one clause, as spaCy itself has "Walk passed the table" at a sentence start; as a
   second conj it opened a chunk at its object). Later in the clause, with no connective before it
   and no verb between, the reference parser coordinates it with the clause verb (``conj``, not a
   parataxis), so the chunk opens at its object ("go down the hallway pass the | stair and ...").
5. **``dep`` clauses** (-5.2 / -0.022). ClearNLP's catch-all ``dep`` for a second imperative
   under the root (or a main-clause conj): ``conj`` when a comma, "and", "then" (...) stands just
   before it, so the chunk starts at that connective; ``parataxis`` otherwise, so it starts at the
   verb.
6. **cc and comma on the following conjunct** (-1.3 / -0.007). ClearNLP hangs ``cc`` (and the
   comma) of a coordination on the conjunct before them, UD on the one after. The chunker opens a
   chunk at the first word governed by a conjunct, so this decides where "and ..." starts. A comma
   moves only onto the sibling whose phrase starts right after it.
7. **Connectives before a clausal conjunct** (-1.9 / -0.009). The comma, "and" and "then" just
   before a conj/dep verb belong to it in UD, whatever spaCy attached them to ("Turn right and exit
   the bathroom, turn right ...": the comma hangs on "exit").
8. **Coordinated prepositional phrases** (runs right after step 5; +0.4 pts exact / +0.0009 F1 when added). "Go down the
   hall and past the sitting area", "pass the tub and into the hall": spaCy makes the second,
   verbless preposition a ``conj`` of the verb (a second clause to the chunker); UD coordinates it
   with the phrase before "and" (the first preposition's object, or the verb's object or adverb),
   which opens no chunk.
9. **Flat coordination** (no effect measured; UD). ClearNLP chains conjuncts (C conj of B, B conj
   of A); UD attaches every conjunct to the first.
9b. **Short "then" clauses** (runs after step 9; +0.7 pts exact / +0.0026 F1 when added). "Pass the
   bed then turn right.", "Exit the room then go straight": a clause joined by "then" alone (no
   "and") is UD ``parataxis``, not ``conj``, as the reference parser has it when one side is
   short (the "then" clause ends the sentence within 5 words, or the first clause before it has at
   most 3). The chunk then starts at the verb and "then" stays with the clause before ("pass the bed
   then | turn right"); longer "then" clauses stay conj, where the release mostly starts the chunk
   at "then".
9c. **Short last comma clause** (runs after step 9b; +0.5 pts exact / +0.0012 F1 when added). "Walk
   past the sofa, go through the door, stop by the bed.": the sentence's last clause, joined by a
   comma alone and at most 5 words long, is UD ``parataxis``, not ``conj``, as the reference parser
   mostly has it for a closing "stop ..."/"wait ..."; the chunker keeps it with the clause before
   ("go through the door stop by the bed"). Longer ones stay conj.
10. **Prepositions** (no effect measured; UD). ``prep`` -> ``pobj`` becomes ``case`` <- ``obl``
   (under a predicate) or ``nmod`` (under a noun); ``prep`` -> ``pcomp`` (a verb) becomes ``mark``
   <- ``advcl``/``acl``; a bare ``prep`` ("walk out") becomes advmod.
11. **Relabel** (:data:`RELABEL`): ROOT->root, dobj->obj, npadvmod->obl:npmod, poss->nmod:poss,
    prt->compound:prt, acomp/oprd->xcomp, ... A directional particle ("turn around", "go back",
    :data:`DIRECTIONAL`) becomes ``advmod``, as in UD's adverb reading (+0.3 pts / +0.0011 when
    added), so "Turn around, go ..." is a lone action phrase that flows into the next chunk. (ClearNLP's ``nmod``, a noun modifier, is renamed
    ``compound`` on reading, before step 9 makes UD ``nmod``s). With labels renamed only,
    exact agreement is about 15 %.
12. **Lemmas** (-4.9 pts exact without the table; boundaries unaffected), toward the reference
    lemmatizer: a val_seen-derived word table (:mod:`fgr2r.text.lemma_table`, regenerated by
    ``benchmarks/chunker_lemmas.py``), then "an" -> "a", comparatives and superlatives
    (JJR/JJS/RBR/RBS) keep their surface form, and -ed adjectives spaCy left as they are take their
    verb lemma ("framed" -> "frame").

Every head change goes through a cycle check, so a step can never break the tree.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from fgr2r.text.words import Word
from fgr2r.text.lemma_table import LEMMA_TABLE


@dataclass(frozen=True)
class SpacyToken:
    """One spaCy token of a sentence: ``head`` is the 0-based index of its head in the sentence
    (the root points to itself); ``tag`` the PTB tag, ``pos`` the UPOS tag, ``dep`` the ClearNLP
    label; ``space`` marks whitespace tokens."""

    text: str
    lemma: str
    tag: str
    pos: str
    dep: str
    head: int
    space: bool = False
    verb_lemma: str | None = None  # the lemma as a verb, for -ed words spaCy did not take as verbs


@dataclass
class _Node:
    text: str
    lemma: str
    tag: str
    pos: str
    dep: str  # the UD relation being built
    head: int  # 0-based index of the head; -1 for the root
    verb_lemma: str | None = None


RELABEL = {
    "ROOT": "root",
    "dobj": "obj",
    "dative": "iobj",
    "nsubjpass": "nsubj:pass",
    "csubjpass": "csubj:pass",
    "auxpass": "aux:pass",
    "neg": "advmod",
    "poss": "nmod:poss",
    "prt": "compound:prt",
    "relcl": "acl:relcl",
    "npadvmod": "obl:npmod",
    "attr": "nsubj",
    "acomp": "xcomp",
    "oprd": "xcomp",
    "quantmod": "advmod",
    "predet": "det:predet",
    "preconj": "cc:preconj",
    "intj": "discourse",
    "meta": "dep",
}

NOMINAL = frozenset({"NOUN", "PROPN", "PRON", "NUM"})


def _nodes(tokens: Sequence[SpacyToken]) -> list[_Node]:
    """Drop whitespace tokens (their dependents go to their head), re-index the heads."""
    keep = [k for k, t in enumerate(tokens) if not t.space]
    if not keep:
        return []
    new_index = {old: new for new, old in enumerate(keep)}

    def resolve(k: int) -> int:
        seen = set()
        while tokens[k].space and k not in seen:
            seen.add(k)
            k = tokens[k].head
        return k

    nodes = []
    for k in keep:
        t = tokens[k]
        head = -1 if t.head == k else new_index.get(resolve(t.head), -1)
        if head == new_index[k]:
            head = -1
        dep = "compound" if t.dep == "nmod" else t.dep  # ClearNLP's nmod is a noun modifier (UD compound)
        nodes.append(_Node(t.text, t.lemma, t.tag, t.pos, dep, head, verb_lemma=t.verb_lemma))
    roots = [k for k, n in enumerate(nodes) if n.head == -1]
    for k in roots[1:]:  # a whitespace root left two roots: keep the first
        nodes[k].head, nodes[k].dep = roots[0], "dep"
    return nodes


def _is_ancestor(nodes: list[_Node], a: int, k: int) -> bool:
    """Whether ``a`` is ``k`` or one of its ancestors."""
    seen = 0
    while k >= 0 and seen <= len(nodes):
        if k == a:
            return True
        k, seen = nodes[k].head, seen + 1
    return False


def _attach(nodes: list[_Node], k: int, head: int) -> bool:
    """Make ``head`` the head of ``k`` unless that would close a cycle."""
    if head >= 0 and _is_ancestor(nodes, k, head):
        return False
    nodes[k].head = head
    return True


def _children(nodes: list[_Node], h: int) -> list[int]:
    return [k for k, n in enumerate(nodes) if n.head == h]


def _left_edge(nodes: list[_Node], k: int) -> int:
    edge, stack = k, [k]
    while stack:
        for c in _children(nodes, stack.pop()):
            edge = min(edge, c)
            stack.append(c)
    return edge


def _reattach_cc_and_punct(nodes: list[_Node]) -> None:
    """ClearNLP hangs ``cc`` and the comma of a coordination on the conjunct before them; UD on
    the conjunct after them. The chunker opens a chunk at the first word governed by a conjunct,
    so this decides where "and ..." starts."""
    moves = {}
    for k, n in enumerate(nodes):
        if n.dep not in ("cc", "punct") or n.head < 0:
            continue
        later = [c for c in _children(nodes, n.head) if c > k and c != k and nodes[c].dep not in ("punct", "cc")]
        if not later:
            continue
        target = min(later, key=lambda c: _left_edge(nodes, c))
        if n.dep == "cc" and nodes[target].dep != "conj":
            conj = [c for c in later if nodes[c].dep == "conj"]
            if not conj:
                continue
            target = min(conj)
        if n.dep == "punct" and _left_edge(nodes, target) != k + 1:
            continue
        moves[k] = target
    for k, target in moves.items():
        nodes[k].head = target


def _connectives_to_conjunct(nodes: list[_Node]) -> None:
    """The comma, "and" and "then" right before a clausal conjunct belong to it in UD, whatever
    spaCy attached them to ("Turn right and exit the bathroom, turn right ...": the comma hangs
    on "exit"). The chunk then starts at the connective."""
    for k, n in enumerate(nodes):
        if n.dep not in ("conj", "dep") or not (n.pos in ("VERB", "AUX") or _is_verb_like(n)):
            continue
        j = k - 1
        while j >= 0 and (nodes[j].dep == "punct" and nodes[j].text in (",", ";", "-", "--")
                          or nodes[j].dep == "cc" or nodes[j].text.lower() == "then"):
            if not _children(nodes, j):
                _attach(nodes, j, k)
            j -= 1


def _flatten_conj(nodes: list[_Node]) -> None:
    """ClearNLP chains conjuncts (C is a conj of B, B of A); UD attaches them all to A."""
    for n in nodes:
        seen = 0
        while n.dep == "conj" and n.head >= 0 and nodes[n.head].dep == "conj" and seen < len(nodes):
            n.head = nodes[n.head].head
            seen += 1


def _then_clauses(nodes: list[_Node]) -> None:
    """"Pass the bed then turn right.", "Exit the room then go straight": a clause joined to the
    main clause by "then" alone, with no "and", is ``parataxis`` in UD. The reference parser has it
    so when one side is short: the "then" clause is the last conjunct and ends the sentence within
    five words, or the clause before it is the sentence's first three words. Longer ones stay
    ``conj`` (the release mostly opens their chunk at "then")."""
    root = next((k for k, n in enumerate(nodes) if n.head < 0), None)
    if root is None:
        return
    conjs = [k for k, n in enumerate(nodes) if n.dep == "conj" and n.head == root]
    for k in conjs:
        n = nodes[k]
        if not (n.pos in ("VERB", "AUX") or _is_verb_like(n)) or k < 1 or nodes[k - 1].text.lower() != "then":
            continue
        if k >= 2 and (nodes[k - 2].dep == "cc" or nodes[k - 2].text.lower() in ("and", "or", "but")):
            continue
        after = sum(1 for m in nodes[k - 1:] if m.dep != "punct")  # "then" to the end
        before = sum(1 for m in nodes[:k - 1] if m.dep != "punct")
        if k == conjs[-1] and after <= THEN_AFTER_MAX or k == conjs[0] and before <= THEN_BEFORE_MAX:
            n.dep = "parataxis"


def _short_comma_clause(nodes: list[_Node]) -> None:
    """"Walk past the dining room, turn right, wait by the door.": the sentence's last clause,
    joined to the main clause by a comma alone, is ``parataxis`` (UD's relation for clauses set
    side by side with no conjunction) when it is short: the reference parser has it so for a
    closing "stop at ..."/"wait by ..." (it opens a chunk there in 3 of 21 val_seen cases within
    five words, in 17 of 35 longer ones), and the chunker then keeps it with the clause before.
    Longer ones stay ``conj``, as for "then" (:func:`_then_clauses`, the same five words)."""
    root = next((k for k, n in enumerate(nodes) if n.head < 0), None)
    if root is None:
        return
    clauses = [k for k, n in enumerate(nodes) if n.dep in ("conj", "parataxis") and n.head == root]
    if not clauses or nodes[clauses[-1]].dep != "conj":
        return
    k = clauses[-1]
    n = nodes[k]
    if k < 1 or nodes[k - 1].text not in (",", ";") or not (n.pos in ("VERB", "AUX") or _is_verb_like(n)):
        return
    if sum(1 for m in nodes[k:] if m.dep != "punct") <= THEN_AFTER_MAX:
        n.dep = "parataxis"


THEN_AFTER_MAX = 5  # words from "then" to the end of the sentence
THEN_BEFORE_MAX = 3  # words of the clause before "then", from the sentence start


def _prepositions(nodes: list[_Node]) -> None:
    """ClearNLP: the preposition heads its object (``prep`` -> ``pobj``). UD: the object is an
    ``obl`` of a predicate or an ``nmod`` of a noun, and the preposition its ``case``."""
    for k, n in enumerate(nodes):
        if n.dep not in ("prep", "agent"):
            continue
        objs = [c for c in _children(nodes, k) if nodes[c].dep in ("pobj", "pcomp")]
        if not objs:
            n.dep = "advmod"
            continue
        o = objs[0]
        head = n.head
        if nodes[o].dep == "pcomp" and nodes[o].pos in ("VERB", "AUX"):
            nodes[o].dep = "advcl" if head < 0 or nodes[head].pos not in NOMINAL else "acl"
            n.dep = "mark"
        else:
            nodes[o].dep = "nmod" if head >= 0 and nodes[head].pos in NOMINAL else "obl"
            n.dep = "case"
        nodes[o].head = head
        if head < 0:
            nodes[o].dep = "root"
        n.head = o
        for c in _children(nodes, k):  # the preposition's other dependents go with the object
            if c != o:
                nodes[c].head = o
    for n in nodes:
        if n.dep in ("pobj", "pcomp"):  # an object whose preposition was lost
            n.dep = "obl"


def _relabel(nodes: list[_Node]) -> None:
    """ClearNLP label names -> UD ones (:data:`RELABEL`); the one root is ``root``."""
    for n in nodes:
        if n.dep == "prt" and n.text.lower() in DIRECTIONAL:  # "turn around", "go back": advmod
            n.dep = "advmod"
        n.dep = RELABEL.get(n.dep, n.dep)
        if n.head < 0:
            n.dep = "root"


NAV_VERBS = frozenset("""
walk turn go exit enter take make head continue stop wait leave pass move keep stand follow step
cross proceed veer travel climb descend ascend start face look bear hang stay circle approach
run jog pause reach curve""".split())
LEFT_RIGHT = frozenset({"left", "right"})
INTRO = frozenset({"then", "and", "now", "so", "next", "just", "finally", "first"})
DIRECTIONAL = frozenset({"left", "right", "around", "straight", "ahead", "forward", "back", "up",
                         "down", "out", "in", "inside", "outside", "away", "backwards", "over"})


def _is_verb_like(n: _Node) -> bool:
    """A navigation verb by its word, whatever spaCy tagged it (it often tags "Turn" a noun)."""
    return n.lemma.lower() in NAV_VERBS or n.text.lower() in NAV_VERBS


def _move_clause_children(nodes: list[_Node], old: int, new: int) -> None:
    for c in _children(nodes, old):
        if c != new and nodes[c].dep in ("conj", "cc", "punct", "parataxis", "dep"):
            nodes[c].head = new


def _imperative_root(nodes: list[_Node]) -> None:
    """en_core_web_sm often misses a sentence-initial imperative: "Turn left and ..." comes out
    as Turn/nsubj <- left/ROOT, "Exit study" as a compound noun, "Exit the bedroom, cross ..."
    as an advcl of "cross". UD (and the reference parser) make the imperative the root."""
    first = 0
    while first < len(nodes) and (nodes[first].dep == "punct" or nodes[first].text.lower() in INTRO):
        first += 1
    if first >= len(nodes):
        return
    w = nodes[first]
    if w.head < 0 or not _is_verb_like(w):
        return
    root = next(k for k, n in enumerate(nodes) if n.head < 0)
    if root < first:
        return
    while w.head != root:  # "Exit(compound) garage(nsubj) ...": climb, taking the noun as object
        h = w.head
        hn = nodes[h]
        w.head, w.dep = hn.head, hn.dep
        hn.head = first
        hn.dep = "dobj" if hn.pos in NOMINAL else "xcomp"
    if w.dep == "advcl":
        if w.tag != "VB" or any(nodes[c].dep in ("mark", "nsubj", "aux") for c in _children(nodes, first)):
            return
    elif w.dep not in ("nsubj", "compound", "nmod", "amod", "npadvmod", "dep", "advmod", "csubj", "attr",
                       "dobj", "pobj", "poss", "nummod"):
        return
    r = nodes[root]
    between = range(first + 1, root)
    separated = any(nodes[k].dep in ("punct", "cc") and nodes[k].head in (root, first) for k in between)
    _move_clause_children(nodes, root, first)
    w.head, w.dep = -1, "ROOT"
    r.head = first
    if r.lemma.lower() in DIRECTIONAL or r.text.lower() in DIRECTIONAL or r.pos in ("ADV", "ADJ", "ADP", "PART"):
        r.dep = "advmod"
    elif r.pos in ("VERB", "AUX"):
        r.dep = "conj" if separated else "xcomp"
    else:
        r.dep = "dobj"


def _pp_imperative(nodes: list[_Node]) -> None:
    """"At the top turn left and walk ...", "At the end turn left and enter ...", "Once in turn
    right": spaCy reads the imperative as the object of the opening preposition ("the top turn"),
    the root being the preposition or the left/right after the verb. UD roots the sentence at the
    verb; the noun before it is the preposition's object, an ``obl`` of the verb."""
    p = 0
    while p < len(nodes) and nodes[p].text.lower() in ("once", "then", "and", "now"):
        p += 1
    if p >= len(nodes) or nodes[p].pos != "ADP":
        return
    objs = [c for c in _children(nodes, p) if nodes[c].dep == "pobj"]
    if not objs or not _is_verb_like(nodes[objs[0]]) or nodes[objs[0]].tag not in ("NN", "NNP", "VB"):
        return
    v = objs[0]
    before = [c for c in _children(nodes, v) if p < c < v]  # "the top" of "the top turn"
    nouns = [c for c in before if nodes[c].dep in ("compound", "amod", "nmod", "nsubj", "poss")
             and nodes[c].pos in ("NOUN", "PROPN", "ADJ")]
    noun = max(nouns) if nouns else None
    root = next(k for k, n in enumerate(nodes) if n.head < 0)
    if root != p:  # "At the end turn left(ROOT)": the left/right (or adverb) after the verb
        if noun is None or not v < root <= v + 2 or nodes[p].head != root:
            return
        if any(nodes[j].pos != "ADV" for j in range(v + 1, root)):
            return
        if nodes[root].text.lower() not in DIRECTIONAL and nodes[root].pos not in ("ADV", "ADJ"):
            return
        _move_clause_children(nodes, root, v)
        nodes[root].head, nodes[root].dep = v, "advmod"
    _move_clause_children(nodes, p, v)
    for c in _children(nodes, p):
        if c != v and nodes[c].dep != "pobj":
            nodes[c].head = v
    for k in range(p):  # "Once" goes with the verb
        if nodes[k].head == p:
            nodes[k].head = v
    nodes[v].head, nodes[v].dep, nodes[v].pos = -1, "ROOT", "VERB"  # a verb, whatever spaCy tagged it
    nodes[p].head, nodes[p].dep = v, "prep" if noun is not None else "advmod"
    if noun is not None:
        nodes[noun].head, nodes[noun].dep = p, "pobj"
        for c in before:
            if c != noun and nodes[c].dep in ("det", "amod", "compound", "poss", "nummod"):
                nodes[c].head = noun


def _conjoined_imperative_under_left_right(nodes: list[_Node]) -> None:
    """"..., look left and go ...", "..., then veer left and continue ...": mid-sentence, spaCy
    makes the imperative the subject (or auxiliary) of the "left"/"right" after it, which it reads
    as a verb and conjoins to the clause before. UD, as for a sentence-initial imperative (step 2):
    the verb heads the conjunct and the left/right is its advmod."""
    for k, n in enumerate(nodes):
        if k < 2 or n.text.lower() not in LEFT_RIGHT or n.head < 0 or n.dep not in ("conj", "dep"):
            continue
        j = k - 1
        v = nodes[j]
        if v.head != k or not _is_verb_like(v) or v.dep not in UNDER_LEFT_RIGHT:
            continue
        v.head, v.dep = n.head, n.dep
        for c in _children(nodes, k):
            if c != j:
                nodes[c].head = j
        n.head, n.dep = j, "advmod"
        v.pos = "VERB"


UNDER_LEFT_RIGHT = frozenset({"nsubj", "aux", "auxpass", "compound", "npadvmod", "amod", "nmod", "dep"})


def _nominal_npadvmod(nodes: list[_Node]) -> None:
    """"Exit the room then ...", "Go down three steps then ...": spaCy's ``npadvmod`` (UD
    ``obl:npmod``) on the verb's noun. The reference parser made such nouns arguments: ``obj``
    with a determiner ("exit the room"), ``obl`` otherwise ("three steps")."""
    for k, n in enumerate(nodes):
        if n.dep == "npadvmod" and n.pos in ("NOUN", "PROPN"):
            n.dep = "dobj" if any(nodes[c].dep == "det" for c in _children(nodes, k)) else "obl"


def _left_right(nodes: list[_Node]) -> None:
    """"turn left" with "left" as a VBN/VBD verb (acl, advcl, xcomp, conj, ROOT): UD makes a bare
    left/right right after a verb its advmod. A conj "left" with its own "and" is a real
    coordination and stays."""
    for k in range(1, len(nodes)):
        n, prev = nodes[k], nodes[k - 1]
        if n.text.lower() not in LEFT_RIGHT or n.head < 0 or n.head == k - 1 and n.dep == "advmod":
            continue
        if not (prev.tag.startswith("VB") or _is_verb_like(prev)):
            continue
        if any(nodes[c].dep in ("det", "poss", "amod") for c in _children(nodes, k)):
            continue
        if n.dep == "conj" and any(nodes[c].dep == "cc" for c in _children(nodes, k)):
            continue  # a coordinated "... and left" stays a conjunct
        if not _attach(nodes, k, k - 1):
            continue
        n.dep = "advmod"
        for c in _children(nodes, k):
            if nodes[c].dep in ("conj", "cc", "punct", "parataxis", "dep"):
                nodes[c].head = k - 1


def _coordinated_pp(nodes: list[_Node]) -> None:
    """"Go down the hall and past the sitting area", "pass the tub and into the hall": spaCy
    makes the second, verbless prepositional phrase a ``conj`` of the verb, as if it were a
    second clause. UD coordinates it with the phrase before the "and" (the first object: the
    second ``obl`` is a conj of the first), a phrase-level coordination that opens no chunk."""
    for k, n in enumerate(nodes):
        if n.dep != "conj" or n.tag != "IN" or n.head < 0 or k < 2:
            continue
        if not any(nodes[c].dep == "pobj" for c in _children(nodes, k)):
            continue
        h = n.head
        if nodes[h].pos not in ("VERB", "AUX") and not _is_verb_like(nodes[h]) and nodes[h].head >= 0:
            continue
        if nodes[k - 1].dep != "cc":
            continue
        before = k - 2 if nodes[k - 2].dep != "punct" else k - 3
        top = before  # the verb's dependent whose phrase ends just before the "and"
        while top >= 0 and nodes[top].head >= 0 and nodes[top].head != h:
            top = nodes[top].head
        if top < 0 or top == h or nodes[top].head != h:
            continue
        if nodes[top].dep == "prep":
            objs = [c for c in _children(nodes, top) if nodes[c].dep == "pobj"]
            if objs:
                _attach(nodes, k, objs[0])
        elif nodes[top].dep in ("dobj", "npadvmod", "advmod"):
            _attach(nodes, k, top)


def _lift_conj_from_nominal(nodes: list[_Node]) -> None:
    """"Turn to your left and exit the door", "Walk to the left of the wall and stop": spaCy makes
    the base-form navigation verb a conj of the noun before "and". UD coordinates like with like,
    so the verb is a conjunct of the nearest verb above that noun."""
    for k, n in enumerate(nodes):
        if n.dep != "conj" or n.head < 0 or n.tag != "VB" or not _is_verb_like(n):
            continue
        h = nodes[n.head]
        if h.pos not in NOMINAL and h.tag not in ("NN", "NNS") or _is_verb_like(h) and h.dep == "ROOT":
            continue
        a = h.head
        while a >= 0 and not (nodes[a].pos in ("VERB", "AUX") or _is_verb_like(nodes[a])):
            a = nodes[a].head
        if a >= 0:
            _attach(nodes, k, a)


SUBORDINATE = frozenset({"advcl", "relcl", "acl", "ccomp", "pcomp", "xcomp"})


def _lift_imperative_conj(nodes: list[_Node]) -> None:
    """"Turn left when you see an opening and walk through ...": spaCy coordinates the imperative
    with the verb of the when-clause; the reference parser mostly with the main clause."""
    for k, n in enumerate(nodes):
        if n.dep != "conj" or n.tag != "VB" or not _is_verb_like(n) or n.head < 0:
            continue
        h = n.head
        while h >= 0 and nodes[h].dep == "conj":
            h = nodes[h].head
        if h < 0 or nodes[h].dep not in SUBORDINATE or nodes[h].tag == "VB":
            continue
        main = nodes[h].head
        while main >= 0 and nodes[main].dep not in ("ROOT", "conj", "dep"):
            main = nodes[main].head
        if main >= 0:
            _attach(nodes, k, main)


def _passed_for_past(nodes: list[_Node]) -> None:
    """"walk passed the counter", "go down the hallway passed the stairs": "passed" is a misspelt
    "past" that spaCy (like the reference parser) reads as a verb, a clause of its own. Right after
    the verb it follows ("go passed the painting"), it is that verb's open complement (``xcomp``;
    one clause, as spaCy itself has it at the start of a sentence). Later in the clause, with no
    connective before it, the reference parser coordinates it with the clause verb (``conj``, not
    spaCy's ``dep``, which would be a parataxis), so its chunk opens at its object."""
    for k, n in enumerate(nodes):
        if k == 0 or n.text.lower() != "passed" or n.tag not in ("VBD", "VBN") or n.head < 0:
            continue
        if n.dep not in PASSED_DEPS or n.head > k:
            continue
        if any(nodes[c].dep in ("nsubj", "nsubjpass", "aux", "auxpass", "mark", "cc") for c in _children(nodes, k)):
            continue
        prev, h = nodes[k - 1], n.head
        if prev.dep in ("punct", "cc") or prev.text.lower() in INTRO:
            continue  # "..., passed the painting", "and passed the door": a clause of its own
        if not (nodes[h].pos in ("VERB", "AUX") or _is_verb_like(nodes[h])):
            continue
        if h == k - 1 or (_is_verb_like(prev) and prev.tag.startswith("VB") and prev.head == h):
            if _attach(nodes, k, k - 1):
                n.dep = "xcomp"
        elif not any(nodes[j].pos in ("VERB", "AUX") for j in range(h + 1, k)):
            n.dep = "conj"


PASSED_DEPS = frozenset({"dep", "conj", "parataxis", "xcomp"})  # spaCy's clause readings of "passed"


CATENATIVE = frozenset("keep start begin continue try need help let want have".split())


def _xcomp_clauses(nodes: list[_Node]) -> None:
    """"Exit bedroom, turn left and stop", "Exit the room then go straight": spaCy makes the second
    imperative an ``xcomp`` of the first. UD's xcomp is an open clausal complement ("keep going",
    "start to walk"); a bare base-form navigation verb (no "to") that follows its head's own words,
    under a head that takes no such complement, is a clause of its own. It becomes a ``dep`` clause
    of the main clause, which :func:`_dep_clauses` then makes a conj or a parataxis."""
    for k, n in enumerate(nodes):
        if n.dep != "xcomp" or n.head < 0 or k < n.head or n.tag != "VB" or not _is_verb_like(n):
            continue
        h = nodes[n.head]
        if h.head >= 0 and h.dep != "conj" or h.lemma.lower() in CATENATIVE:
            continue
        if any(nodes[c].dep in ("aux", "mark") for c in _children(nodes, k)):
            continue
        n.dep = "dep"


def _dep_clauses(nodes: list[_Node]) -> None:
    """ClearNLP's ``dep`` for a second imperative ("..., turn left", "then walk ..."): UD says
    ``conj`` when a connective ("then", a comma, "and") opens the clause, so the chunk starts
    there; ``parataxis`` when nothing does, so the chunk starts at the verb."""
    for k, n in enumerate(nodes):
        if n.dep != "dep" or not (n.pos in ("VERB", "AUX") or _is_verb_like(n)):
            continue
        if n.head < 0 or nodes[n.head].head >= 0 and nodes[n.head].dep not in ("conj",):
            continue
        prev = nodes[k - 1] if k > 0 else None
        opener = prev is not None and (prev.dep == "punct" and prev.text in (",", ";", "-", "--")
                                       or prev.dep == "cc" or prev.text.lower() in INTRO)
        n.dep = "conj" if opener else "parataxis"


VERBAL_LEMMA_TAGS = frozenset({"JJ", "NN", "VBN", "VBD"})
KEEP_SURFACE_TAGS = frozenset({"JJR", "JJS", "RBR", "RBS"})


def _lemma(n: _Node, table: Mapping[str, str]) -> str:
    """Lemmas as the reference lemmatizer wrote them (rules and table derived from val_seen)."""
    low = n.text.lower()
    if low in table:
        return table[low]
    if low == "an":
        return "a"
    if n.tag in KEEP_SURFACE_TAGS:
        return low
    if n.verb_lemma and low.endswith("ed"):
        return n.verb_lemma
    return n.lemma.lower()


def sentence_to_ud(tokens: Sequence[SpacyToken], lemma_table: Mapping[str, str] = LEMMA_TABLE) -> list[Word]:
    """One spaCy sentence -> UD words (1-based heads, 0 for the root).

    ``lemma_table`` maps lower-cased words to the lemma to write (see :mod:`fgr2r.text.lemma_table`).
    """
    nodes = _nodes(tokens)
    if not nodes:
        return []
    _pp_imperative(nodes)
    _nominal_npadvmod(nodes)
    _imperative_root(nodes)
    _conjoined_imperative_under_left_right(nodes)
    _left_right(nodes)
    _lift_conj_from_nominal(nodes)
    _lift_imperative_conj(nodes)
    _passed_for_past(nodes)
    _xcomp_clauses(nodes)
    _dep_clauses(nodes)
    _coordinated_pp(nodes)
    _reattach_cc_and_punct(nodes)
    _connectives_to_conjunct(nodes)
    _flatten_conj(nodes)
    _then_clauses(nodes)
    _short_comma_clause(nodes)
    _prepositions(nodes)
    _relabel(nodes)
    return [Word(n.text, _lemma(n, lemma_table), n.dep, n.head + 1) for n in nodes]


def sentences_to_ud(sentences: Sequence[Sequence[SpacyToken]],
                    lemma_table: Mapping[str, str] = LEMMA_TABLE) -> list[list[Word]]:
    """The sentences of one text -> UD words (empty sentences dropped)."""
    out = [sentence_to_ud(s, lemma_table) for s in sentences]
    return [s for s in out if s]


def _wants_verb_lemma(text: str, lemma: str, tag: str) -> bool:
    low = text.lower()
    return lemma.lower() == low and tag in VERBAL_LEMMA_TAGS and low.endswith("ed")


def doc_tokens(doc, verb_lemma: Callable[[str], str] | None = None) -> list[list[SpacyToken]]:
    """A spaCy ``Doc`` -> per sentence, its :class:`SpacyToken` records.

    ``verb_lemma(word)`` (the spaCy lemmatizer's lemma of the word as a verb) fills
    ``SpacyToken.verb_lemma`` where the lemma normalisation may need it."""
    out = []
    for sent in doc.sents:
        start = sent.start
        out.append([SpacyToken(t.text, t.lemma_, t.tag_, t.pos_, t.dep_, t.head.i - start, t.is_space,
                               verb_lemma(t.text) if verb_lemma is not None
                               and _wants_verb_lemma(t.text, t.lemma_, t.tag_) else None)
                    for t in sent])
    return out


def doc_to_ud(doc, verb_lemma: Callable[[str], str] | None = None) -> list[list[Word]]:
    """A spaCy ``Doc`` -> per sentence, UD :class:`Word` records for the chunker."""
    return sentences_to_ud(doc_tokens(doc, verb_lemma))
