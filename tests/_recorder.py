"""A simulator wrapper that remembers the parameters of every call, in call order."""


class Recorder:
    def __init__(self, sim):
        self.sim, self.calls = sim, []

    def identity(self):
        return self.sim.identity()

    def estimate_cost(self, p):
        return self.sim.estimate_cost(p)

    def __call__(self, p):
        self.calls.append(p)
        return self.sim(p)
