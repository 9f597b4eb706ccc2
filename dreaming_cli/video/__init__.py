"""Videos of a trained agent: policy rollouts and open-loop predictions (docs/method.md §6, the paper's Fig. 4).

    frames.py           panel composition: upscaling, borders, labels, text bars
    font.py             a 5×7 bitmap font drawn with numpy
    rollout.py          the policy's episodes, scene render beside the agent's input
    openloop.py         the prediction itself: context filter, open-loop prior, decode -> arrays
    openloop_frames.py  pictures of a prediction: video frames and the Fig. 4 strip
    decoder.py          which decoder draws the model's frames (own, probe, or a fitted probe)
    probe_fit.py        fitting a probe decoder on a frozen model's features
    sources.py          episodes to predict: the run's replay or fresh rollouts
    paths.py            which checkpoint, and where the files go
    writer.py           atomic mp4 and PNG writing
"""
