"""
Batches of input-log records: several ticks of ``~/inputs`` in one message.

The supervisor node ticks at every range's arrival (``tick_on_range``), up to three times the
control rate with three links, and one message per tick would cost as many DDS writes as its
commands. So it gathers the records (:func:`formation_keeper.core.inputlog.encode_inputs`,
unchanged) of ``inputs_period`` seconds into one ``std_msgs/Float64MultiArray``: each record
preceded by its length, and the layout's only dimension labelled :data:`BATCH_LABEL` with the
number of records as its size and the length of the data as its stride::

    layout.dim = [('records', k, len(data))]
    data = [len_0, record_0..., len_1, record_1..., ..., len_{k-1}, record_{k-1}...]

A message without that label is one record, as every log before batching holds, so
:func:`records_of` reads old and new logs alike (docs/algorithm.md Sec. 9.1).
"""

from __future__ import annotations

from typing import Any, Sequence

from formation_keeper.core.errors import FormationKeeperError

# The label of the layout dimension that marks a batch of records.
BATCH_LABEL = 'records'


def join_records(records: Sequence[Sequence[float]]) -> list[float]:
    """The data of a batch: each record preceded by its length."""
    out: list[float] = []
    for record in records:
        out.append(float(len(record)))
        out.extend(record)
    return out


def split_records(data: Sequence[float], count: int) -> list[Sequence[float]]:
    """Inverse of :func:`join_records` for a batch of ``count`` records."""
    out = []
    pos = 0
    for _ in range(count):
        if pos >= len(data):
            raise FormationKeeperError(f'input-log batch of {len(data)} values holds fewer '
                                       f'than its {count} records')
        size = data[pos]
        if not (size >= 0 and size == int(size) and pos + 1 + int(size) <= len(data)):
            raise FormationKeeperError(f'input-log batch holds a bad record length {size}')
        out.append(data[pos + 1:pos + 1 + int(size)])
        pos += 1 + int(size)
    if pos != len(data):
        raise FormationKeeperError(f'input-log batch of {len(data)} values has '
                                   f'{len(data) - pos} values after its {count} records')
    return out


def records_of(data: Sequence[float], labels: Sequence[str],
               sizes: Sequence[int]) -> list[Sequence[float]]:
    """
    The records of one ``~/inputs`` message, given its data and its layout's dimension labels
    and sizes: a batch (first label :data:`BATCH_LABEL`) or a single record.
    """
    if labels and labels[0] == BATCH_LABEL:
        return split_records(data, int(sizes[0]))
    return [data]


def message_records(msg: Any) -> list[Sequence[float]]:
    """
    The records of one ``~/inputs`` message, from anything shaped like a
    ``std_msgs/Float64MultiArray`` (``data`` and ``layout.dim`` with ``label`` and ``size``;
    the core imports no messages).
    """
    dims = msg.layout.dim
    return records_of(list(msg.data), [d.label for d in dims], [d.size for d in dims])
