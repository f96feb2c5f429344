"""Transport ends for driving a real `Learner` in unit tests: a stream that hands out queued items once, a publisher
that drops what it is given."""


class Stream:
    def __init__(self, items) -> None:
        self.items = list(items)

    def drain(self, max_items=None):
        out, self.items = self.items, []
        return out

    def close(self) -> None:
        pass


class Publisher:
    def publish(self, msg) -> None:
        pass

    def close(self) -> None:
        pass
