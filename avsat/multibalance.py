"""placeholder"""


def fixed_points(*args, **kwargs):
    raise NotImplementedError
