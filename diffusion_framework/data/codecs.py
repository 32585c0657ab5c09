"""Image compression for replay-buffer arrays, and a fast reader for their chunks.

Two jobs:
- `image_encoding(name)` turns a compressor name ("lz4", "zstd", "jpegxl", "jpeg2k", "none")
  into the zarr 3 `serializer`/`compressors` arguments. The JPEG codecs come from
  imagecodecs (lossless mode) through the small zarr 3 codec `ImagecodecsCodec` below.
- `ChunkReader` reads rows of an array stored on a local disk by opening its chunk files
  and decoding them directly. zarr 3 costs ~0.5 ms per read call (its async machinery);
  a two-frame window of a 96x96 camera costs ~0.04 ms this way, which is what lets a
  DataLoader keep up with a GPU. Layouts it does not understand fall back to zarr.
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

import numcodecs
import numpy as np
import zarr
import zarr.codecs as zc
from zarr.abc.codec import ArrayBytesCodec
from zarr.core.common import parse_named_configuration
from zarr.registry import register_codec

from diffusion_framework.common.optional import require

if TYPE_CHECKING:
    from typing import Self

    from zarr.core.array_spec import ArraySpec
    from zarr.core.buffer import Buffer, NDBuffer

IMAGE_COMPRESSORS = ("lz4", "zstd", "jpegxl", "jpeg2k", "none")
_CODEC_NAME = "diffusion_framework.image"


def _imagecodecs() -> Any:
    return require("imagecodecs", "codecs", "JPEG-XL / JPEG 2000")


def _image_functions(fmt: str) -> tuple[Callable[[np.ndarray], bytes], Callable[[bytes], np.ndarray]]:
    """Lossless encode/decode functions of one imagecodecs format."""
    ic = _imagecodecs()
    if fmt == "jpegxl":
        return (lambda img: ic.jpegxl_encode(img, lossless=True, effort=3)), ic.jpegxl_decode
    if fmt == "jpeg2k":
        return (lambda img: ic.jpeg2k_encode(img, level=0)), ic.jpeg2k_decode
    raise ValueError(f"unknown image format {fmt!r}; expected 'jpegxl' or 'jpeg2k'")


def image_codec_available(fmt: str) -> bool:
    """Whether imagecodecs is installed and built with `fmt` ("jpegxl" or "jpeg2k")."""
    try:
        ic = _imagecodecs()
    except ImportError:
        return False
    check = {"jpegxl": "JPEGXL", "jpeg2k": "JPEG2K"}[fmt]
    return bool(getattr(getattr(ic, check, None), "available", False))


@dataclass(frozen=True)
class ImagecodecsCodec(ArrayBytesCodec):
    """zarr 3 array->bytes codec: a chunk of k RGB frames (k,H,W,3) stored as one lossless
    JPEG-XL / JPEG 2000 image of size (k*H, W, 3)."""

    is_fixed_size = False
    format: str

    def __init__(self, *, format: str) -> None:  # noqa: A002 - the JSON field name
        _image_functions(format)
        object.__setattr__(self, "format", format)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        _, config = parse_named_configuration(data, _CODEC_NAME)
        return cls(**config)

    def to_dict(self) -> dict[str, Any]:
        return {"name": _CODEC_NAME, "configuration": {"format": self.format}}

    def decode_bytes(self, data: bytes, shape: tuple[int, ...]) -> np.ndarray:
        return np.asarray(_image_functions(self.format)[1](data)).reshape(shape)

    async def _decode_single(self, chunk_bytes: Buffer, chunk_spec: ArraySpec) -> NDBuffer:
        arr = self.decode_bytes(chunk_bytes.to_bytes(), chunk_spec.shape)
        return chunk_spec.prototype.nd_buffer.from_ndarray_like(arr)

    async def _encode_single(self, chunk_array: NDBuffer, chunk_spec: ArraySpec) -> Buffer:
        frames = np.ascontiguousarray(chunk_array.as_ndarray_like())
        k, h, w, c = frames.shape
        data = _image_functions(self.format)[0](frames.reshape(k * h, w, c))
        return chunk_spec.prototype.buffer.from_bytes(data)

    def compute_encoded_size(self, input_byte_length: int, chunk_spec: ArraySpec) -> int:
        raise NotImplementedError("compressed image size is data dependent")


register_codec(_CODEC_NAME, ImagecodecsCodec)


def image_encoding(name: str) -> dict[str, Any]:
    """zarr `create_array` keyword arguments (serializer, compressors) for an image compressor."""
    if name == "lz4":
        return {"compressors": zc.BloscCodec(cname="lz4", clevel=5, shuffle="bitshuffle")}
    if name == "zstd":
        return {"compressors": zc.BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle")}
    if name in ("jpegxl", "jpeg2k"):
        if not image_codec_available(name):
            raise ValueError(f"image compressor {name!r} is not available in this imagecodecs build")
        return {"serializer": ImagecodecsCodec(format=name), "compressors": None}
    if name == "none":
        return {"compressors": None}
    raise ValueError(f"unknown image compressor {name!r}; expected one of {IMAGE_COMPRESSORS}")


def lowdim_encoding() -> dict[str, Any]:
    """zarr `create_array` keyword arguments for low-dimensional arrays."""
    return {"compressors": zc.BloscCodec(cname="zstd", clevel=3, shuffle="shuffle")}


def describe_codecs(arr: zarr.Array) -> str:
    """Short human-readable description of an array's codec chain, e.g. 'blosc(lz4,5,bitshuffle)'."""
    parts = []
    for codec in arr.metadata.codecs:
        if isinstance(codec, zc.BytesCodec):
            continue
        if isinstance(codec, zc.BloscCodec):
            parts.append(f"blosc({codec.cname.value},{codec.clevel},{codec.shuffle.value})")
        elif isinstance(codec, ImagecodecsCodec):
            parts.append(f"{codec.format}(lossless)")
        elif isinstance(codec, zc.ShardingCodec):
            parts.append(f"sharding{tuple(codec.chunk_shape)}")
        else:
            parts.append(type(codec).__name__)
    return "+".join(parts) or "none"


def _direct_decoder(arr: zarr.Array) -> Callable[[bytes], np.ndarray] | None:
    """bytes -> chunk ndarray for the codec chains we write ourselves; None otherwise."""
    meta = arr.metadata
    if getattr(meta, "zarr_format", None) != 3:
        return None
    shape = tuple(meta.chunk_grid.chunk_shape)
    dtype = arr.dtype
    codecs = list(meta.codecs)
    if len(codecs) == 1 and isinstance(codecs[0], ImagecodecsCodec):
        image = codecs[0]
        return lambda data: image.decode_bytes(data, shape)
    if not codecs or not isinstance(codecs[0], zc.BytesCodec) or len(codecs) > 2:
        return None
    if dtype.itemsize > 1 and codecs[0].endian is not None and codecs[0].endian.value != sys.byteorder:
        return None
    if len(codecs) == 1:
        return lambda data: np.frombuffer(data, dtype=dtype).reshape(shape)
    if not isinstance(codecs[1], zc.BloscCodec):
        return None
    blosc = numcodecs.Blosc()  # blosc frames are self-describing: any settings decode them
    nbytes = int(np.prod(shape)) * dtype.itemsize

    def decode(data: bytes) -> np.ndarray:
        out = np.empty(nbytes, dtype=np.uint8)
        blosc.decode(data, out=out)
        return out.view(dtype).reshape(shape)

    return decode


class NumpyReader:
    """`read(start, stop)` / `take(rows)` over an in-memory array (read returns a view)."""

    def __init__(self, arr: np.ndarray) -> None:
        self._arr = arr

    def read(self, start: int, stop: int) -> np.ndarray:
        return self._arr[start:stop]

    def take(self, rows: np.ndarray) -> np.ndarray:
        return self._arr[rows]


class ChunkReader:
    """`read(start, stop)` / `take(rows)` over a zarr array chunked along the first axis only.

    Local-disk arrays with our codec chains are read by opening chunk files directly (fast,
    fork safe, no event loop); anything else (memory stores, foreign layouts) goes through
    zarr's own indexing. Both paths return identical arrays (tested).
    """

    def __init__(self, arr: zarr.Array, direct: bool = True) -> None:
        self._arr = arr
        self.dtype = arr.dtype
        self.row_shape = tuple(arr.shape[1:])
        chunk_shape = tuple(arr.metadata.chunk_grid.chunk_shape) if hasattr(arr.metadata, "chunk_grid") else None
        self._rows_per_chunk = chunk_shape[0] if chunk_shape else 0
        self._fill = getattr(arr.metadata, "fill_value", 0)
        self._decode = None
        if direct and isinstance(arr.store, zarr.storage.LocalStore) and chunk_shape and chunk_shape[1:] == self.row_shape:
            self._decode = _direct_decoder(arr)
            self._dir = os.path.join(str(arr.store.root), arr.path)
            self._encode_key = arr.metadata.encode_chunk_key
            self._zeros = (0,) * len(self.row_shape)

    @property
    def direct(self) -> bool:
        """Whether reads bypass zarr (local chunk files with a codec chain we decode)."""
        return self._decode is not None

    def _chunk(self, index: int) -> np.ndarray:
        path = os.path.join(self._dir, self._encode_key((index, *self._zeros)))
        try:
            with open(path, "rb") as f:
                return self._decode(f.read())
        except FileNotFoundError:  # zarr does not write chunks that equal the fill value
            return np.full((self._rows_per_chunk, *self.row_shape), self._fill, dtype=self.dtype)

    def read(self, start: int, stop: int) -> np.ndarray:
        if self._decode is None:
            return np.asarray(self._arr[start:stop])
        out = np.empty((max(stop - start, 0), *self.row_shape), dtype=self.dtype)
        rpc = self._rows_per_chunk
        for chunk in range(start // rpc, -(-stop // rpc)):
            c0 = chunk * rpc
            lo, hi = max(start, c0), min(stop, c0 + rpc)
            out[lo - start:hi - start] = self._chunk(chunk)[lo - c0:hi - c0]
        return out

    def take(self, rows: np.ndarray) -> np.ndarray:
        """Rows at arbitrary indices (any shape); each chunk is decoded once."""
        rows = np.asarray(rows, dtype=np.int64)
        flat = rows.ravel()
        if self._decode is None:
            unique, inverse = np.unique(flat, return_inverse=True)
            return np.asarray(self._arr.get_orthogonal_selection((unique,)))[inverse].reshape(*rows.shape, *self.row_shape)
        rpc = self._rows_per_chunk
        chunks, inverse = np.unique(flat // rpc, return_inverse=True)
        decoded = np.empty((len(chunks), rpc, *self.row_shape), dtype=self.dtype)
        for u, chunk in enumerate(chunks):
            decoded[u] = self._chunk(int(chunk))
        return decoded[inverse, flat - chunks[inverse] * rpc].reshape(*rows.shape, *self.row_shape)
