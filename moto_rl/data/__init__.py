"""Episode data: the on-disk format and the loaders that feed training."""
from moto_rl.data.format import (Episode, EpisodeError, episode_path, iter_episode_paths, read_episode,
                                 read_meta, write_episode)

__all__ = ["Episode", "EpisodeError", "episode_path", "iter_episode_paths", "read_episode",
           "read_meta", "write_episode"]
