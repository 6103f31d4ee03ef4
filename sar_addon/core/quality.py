"""The two speeds of a fill: "final", SAR's generation as it ships (the default, bit for bit the
fill without this option), and "draft", one pass of a network over each gap (the "parallel"
graph: no sequential steps), for the feedback of a drag. Which network drafts is DRAFT_SOURCE:
SAR's own network run on a one-level graph, or the BERT-like network where its file ships
beside the add-on's model; model/tools/draft_eval measures both at the same cost, and a new
network is one line here."""
from pathlib import Path

from .errors import FillError
from .models import DEFAULT_MODEL

QUALITIES = ("final", "draft")
DRAFT_GRAPH = "parallel"
DRAFT_SOURCE = "sar"  # "sar": the fill's own model file; "bert": BERT_MODEL
BERT_MODEL = Path(DEFAULT_MODEL).with_name("draft_model.pt")


def choose(quality, model_path, graph):
    """(model file, graph) a fill of `quality` runs, given the final fill's (model_path, graph)."""
    if quality not in QUALITIES:
        raise FillError(f"quality must be one of {', '.join(QUALITIES)}, not {quality!r}")
    if quality == "final":
        return model_path, graph
    return (BERT_MODEL if DRAFT_SOURCE == "bert" else model_path), DRAFT_GRAPH
