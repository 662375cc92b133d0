"""Small ONNX graph passes used after ``torch.onnx.export``.

The TorchScript exporter deduplicates equal initializers (for example the zero biases of
several convs) and routes the copies through ``Identity`` nodes; :func:`inline_identity_initializers`
points every consumer straight at the initializer and drops those nodes, so each weight of a
Conv is an initializer (what the reduced-precision passes look for).

:func:`compact_names` shortens the file without touching what it computes: the exporter names
every intermediate tensor after its node's module path (``/model/fnet/layers.1/.../Mul_output_0``)
and shape inference stores a ``value_info`` for each; in the unrolled compact graph those take
about 5.5 of its 16.9 MB. Node names, the graph's inputs and outputs and the initializers keep
their names (``emr bench --profile`` reads the module path from the node names).
"""

from __future__ import annotations

import onnx


def inline_identity_initializers(model: onnx.ModelProto) -> int:
    """Replace ``Identity(initializer)`` outputs by the initializer itself, in place.

    Identities whose output is a graph output are kept.

    Returns:
        The number of Identity nodes removed.
    """
    graph = model.graph
    inits = {i.name for i in graph.initializer}
    outputs = {o.name for o in graph.output}
    alias = {n.output[0]: n.input[0] for n in graph.node
             if n.op_type == "Identity" and n.input[0] in inits and n.output[0] not in outputs}
    if not alias:
        return 0
    kept = [n for n in graph.node if not (n.op_type == "Identity" and n.output[0] in alias)]
    for node in kept:
        node.input[:] = [alias.get(name, name) for name in node.input]
    del graph.node[:]
    graph.node.extend(kept)
    return len(alias)


def node_count(model: onnx.ModelProto) -> int:
    """Nodes of the main graph (``Constant`` nodes included)."""
    return len(model.graph.node)


def compact_names(model: onnx.ModelProto) -> int:
    """Rename the main graph's intermediate tensors to short ids and drop its ``value_info``,
    in place (a graph with subgraphs keeps its names: they may refer to outer tensors).

    Returns:
        The number of tensors renamed.
    """
    graph = model.graph
    del graph.value_info[:]
    if any(attr.type in (onnx.AttributeProto.GRAPH, onnx.AttributeProto.GRAPHS)
           for node in graph.node for attr in node.attribute):
        return 0
    kept = ({i.name for i in graph.input} | {o.name for o in graph.output}
            | {i.name for i in graph.initializer} | {""})
    names: dict[str, str] = {}
    for node in graph.node:
        for name in node.output:
            if name not in kept and name not in names:
                names[name] = f"v{len(names):x}"
    for node in graph.node:
        node.input[:] = [names.get(name, name) for name in node.input]
        node.output[:] = [names.get(name, name) for name in node.output]
    return len(names)
