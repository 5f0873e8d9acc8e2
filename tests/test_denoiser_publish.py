"""What the denoiser service publishes of a conditioned block (in process, no Zenoh)."""

import numpy as np

from eha.codec import decode_strict
from eha.messages import DenoisedSample
from eha.services.denoiser.pipeline import ConditionedBlock
from eha.services.denoiser.service import DenoiserService, DenoiserSettings
from fakes import RecordingSession


def test_a_non_finite_row_is_counted_as_unpublishable_and_neither_sent_nor_counted_as_published():
    session = RecordingSession()
    service = DenoiserService(DenoiserSettings(), session=session)
    n = 5
    rng = np.random.default_rng(2)
    cols = [np.arange(100, 100 + n, dtype=np.int64)] + [rng.standard_normal(n) for _ in range(7)]
    cols[6][3] = np.nan  # row 3's acceleration
    service._publish(ConditionedBlock(*cols), "sim", 96)
    sent = [decode_strict(DenoisedSample, p) for p in session.payloads(service.keys.sensor_denoised)]
    assert [m.seq for m in sent] == [100, 101, 102, 104]
    assert sent[0] == DenoisedSample(source="sim", delay=96,
                                     **{f: c[0].item() for f, c in zip(ConditionedBlock._fields, cols)})
    assert service.counted("unpublishable") == 1 and service.counted("published") == 4
