"""Random draws inside compiled code, from a NumPy generator's own bit generator, and the
machine code of a numba function for fixed argument types.

``draw_addresses`` and ``integer_address`` give the C functions of a ``Generator``'s bit
generator; ``next_double`` and ``integer_below`` call them from numba code, drawing exactly
what ``rng.random()`` and ``rng.integers(0, n)`` draw and moving the same state.
``draws_of(rng)`` packs those addresses as one ``Draws``; the compiled rules draw through
``uniform(draws)`` and ``integer(draws, n)``, which take either a ``Draws`` or a generator
itself, so each rule is written once for callers of both kinds. No ROS here.
"""

from __future__ import annotations

import ctypes
from collections import namedtuple

import numba
import numpy as np
from llvmlite import ir  # a numba dependency; the draw intrinsic is written in its IR
from numba.extending import intrinsic, overload


def compiled_for(dispatcher, *example):
    """The machine code ``dispatcher`` (a numba function) runs for arguments of the types of
    ``example`` (compiled, or loaded from numba's cache, now if not yet): the same function,
    called without the dispatcher's matching of every argument's type to its signatures.
    A caller that calls it once a step with arguments of those types always (a node) skips
    that matching, which walks every argument (and every field of a namedtuple argument) in
    Python on each call. With numba's compilation turned off (``NUMBA_DISABLE_JIT``) it is
    the function itself."""
    compile_ = getattr(dispatcher, "compile", None)
    if compile_ is None:
        return dispatcher
    return compile_(tuple(numba.typeof(value) for value in example))


# -- uniform draws from a NumPy generator, inside compiled code --------------------------

def draw_addresses(rng: np.random.Generator) -> tuple[int, int]:
    """(address of the C function ``next_double``, address of its state) of ``rng``'s bit
    generator, for ``next_double`` in compiled code: one call there draws what
    ``rng.random()`` draws and moves the same state, without ``rng.random()``'s layers of
    Python, and without the unboxing of a whole generator that passing ``rng`` into compiled
    code costs. Valid while ``rng`` lives; no lock is taken, so one thread at a time."""
    ct = rng.bit_generator.ctypes
    return ctypes.cast(ct.next_double, ctypes.c_void_p).value, ct.state_address


def integer_address(rng: np.random.Generator) -> int:
    """Address of the C function ``next_uint32`` of ``rng``'s bit generator, for
    ``integer_below`` in compiled code (with the state address of ``draw_addresses``)."""
    return ctypes.cast(rng.bit_generator.ctypes.next_uint32, ctypes.c_void_p).value


if numba.config.DISABLE_JIT:
    def next_double(fn_address, state_address):
        """``rng.random()`` of the generator whose ``draw_addresses`` these are."""
        function = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_void_p)(fn_address)
        return function(ctypes.c_void_p(state_address))

    def next_uint32(fn_address, state_address):
        """The bit generator's next 32 random bits (``integer_address``)."""
        function = ctypes.CFUNCTYPE(ctypes.c_uint32, ctypes.c_void_p)(fn_address)
        return function(ctypes.c_void_p(state_address))
else:
    def _bits_call(name, return_type, numba_type, doc):
        """An intrinsic ``name(fn_address, state_address)`` that calls a bit generator's C
        function ``fn(state)``, which returns ``return_type`` (llvmlite; ``numba_type``)."""
        def call(typingctx, fn_address, state_address):
            if not (isinstance(fn_address, numba.types.Integer)
                    and isinstance(state_address, numba.types.Integer)):
                return None

            def codegen(context, builder, signature, args):
                voidptr = ir.IntType(8).as_pointer()
                function = builder.inttoptr(
                    args[0], ir.FunctionType(return_type, [voidptr]).as_pointer())
                return builder.call(function, [builder.inttoptr(args[1], voidptr)])

            return numba_type(fn_address, state_address), codegen
        call.__name__ = call.__qualname__ = name
        call.__doc__ = doc
        return intrinsic(call)

    next_double = _bits_call(
        "next_double", ir.DoubleType(), numba.types.float64,
        "``rng.random()`` of the generator whose ``draw_addresses`` these are: a call of its "
        "bit generator's ``next_double(state)``, as ``Generator.random`` makes it.")
    next_uint32 = _bits_call(
        "next_uint32", ir.IntType(32), numba.types.uint32,
        "The bit generator's next 32 random bits (``integer_address``): a call of its "
        "``next_uint32(state)``.")


if numba.config.DISABLE_JIT:
    def voidptr(address):
        """The address as a pointer (compiled code only; here the address itself)."""
        return address
else:
    @intrinsic
    def voidptr(typingctx, address):
        """The integer ``address`` as a ``void *`` (for ``numba.carray``)."""
        if not isinstance(address, numba.types.Integer):
            return None

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], ir.IntType(8).as_pointer())

        return numba.types.voidptr(address), codegen


@numba.njit(cache=True, nogil=True, inline="always")
def integer_below(n, fn32_address, state_address):
    """``rng.integers(0, n)`` for 1 <= n <= 2**31, drawn here from the generator of
    ``integer_address`` and ``draw_addresses``: NumPy's way for an int64 scalar, Lemire's
    multiply-and-reject on ``next_uint32`` (no draw at all for n = 1), so the same draws
    and the same generator state as the generator's own call. (The bound keeps the product
    of a 32-bit draw and n within an int64.)"""
    if n <= 1:
        return 0
    m = next_uint32(fn32_address, state_address) * n  # uint32 * int64: an int64
    leftover = m & 0xFFFFFFFF
    if leftover < n:
        threshold = (0x100000000 - n) % n  # NumPy's (2**32 - 1 - (n - 1)) % n
        while leftover < threshold:
            m = next_uint32(fn32_address, state_address) * n  # uint32 * int64: an int64
            leftover = m & 0xFFFFFFFF
    return m >> 32


#: The addresses of a generator's bit generator that compiled code draws from: its
#: ``next_double`` and ``next_uint32`` functions and its state (``draws_of``).
Draws = namedtuple("Draws", "next_double state next_uint32")


def draws_of(rng: np.random.Generator) -> Draws:
    """``rng``'s ``Draws``, for ``uniform`` and ``integer`` in compiled code: the same draws
    from the same state as ``rng.random()`` and ``rng.integers(0, n)``. Valid while ``rng``
    lives; one thread at a time."""
    fn_address, state_address = draw_addresses(rng)
    return Draws(fn_address, state_address, integer_address(rng))


def uniform(draws):
    """``rng.random()``, from a ``Draws`` or from a generator itself (either in compiled
    code)."""
    if isinstance(draws, np.random.Generator):
        return draws.random()
    return next_double(draws.next_double, draws.state)


def integer(draws, n):
    """``rng.integers(0, n)`` for 1 <= n <= 2**31, from a ``Draws`` or a generator."""
    if isinstance(draws, np.random.Generator):
        return draws.integers(0, n)
    return integer_below(n, draws.next_uint32, draws.state)


def integer_in_loop(draws, n):
    """``integer(draws, n)`` inlined into its compiled caller: for Dyna-Q's planning loop,
    which draws twice a backup (elsewhere a call is the better code)."""
    return integer(draws, n)


# The overloads that make ``uniform`` and ``integer`` compiled code.

@overload(uniform)
def _uniform(draws):
    if isinstance(draws, numba.types.NumPyRandomGeneratorType):
        return lambda draws: draws.random()
    return lambda draws: next_double(draws.next_double, draws.state)


@overload(integer)
def _integer(draws, n):
    if isinstance(draws, numba.types.NumPyRandomGeneratorType):
        return lambda draws, n: draws.integers(0, n)
    return lambda draws, n: integer_below(n, draws.next_uint32, draws.state)


@overload(integer_in_loop, inline="always")
def _integer_in_loop_from_generator(draws, n):
    if isinstance(draws, numba.types.NumPyRandomGeneratorType):
        return lambda draws, n: draws.integers(0, n)
    return None


@overload(integer_in_loop)
def _integer_in_loop_from_addresses(draws, n):
    # (integer_below's loop does not inline into numba's IR as it stands: a call)
    if not isinstance(draws, numba.types.NumPyRandomGeneratorType):
        return lambda draws, n: integer_below(n, draws.next_uint32, draws.state)
    return None
