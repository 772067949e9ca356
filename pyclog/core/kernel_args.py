"""Kernel arguments bound by name: one table says what each argument name holds, every kernel takes
its arguments from it by its own parameter names.

The program is built with ``-cl-kernel-arg-info``, so each kernel reports the names of its parameters;
the order of a kernel's parameter list is then the kernel source's business alone, and the host
states each argument once (a buffer, or a scalar of the kernel's type: np.int32, the build's real
or preal). Arguments are set once, when a kernel is bound, and again only when a table entry
changes (a larger buffer, a shorter work list): setting an argument costs more than a launch.
"""

from __future__ import annotations

from pyclog.errors import DeviceError


def arg_names(kernel) -> list[str]:
    """The parameter names of kernel, in order (needs a program built with -cl-kernel-arg-info)."""
    import pyopencl as cl

    try:
        return [kernel.get_arg_info(i, cl.kernel_arg_info.NAME) for i in range(kernel.num_args)]
    except cl.Error as exc:  # a driver that keeps no argument names cannot run pyclog's binding
        raise DeviceError(f"the OpenCL driver does not report the argument names of kernel "
                          f"{kernel.function_name!r} ({exc}); pyclog needs -cl-kernel-arg-info") from None


class ArgumentTable:
    """name -> value for every kernel argument of a Simulation, and the kernels bound to it."""

    def __init__(self, values: dict):
        self.values = dict(values)
        self._bound: list[tuple[object, dict[str, int], frozenset[str]]] = []

    def args_for(self, kernel, **own) -> list:
        """kernel's arguments in its order: own values (for this kernel alone) first, then the table's."""
        out = []
        for name in arg_names(kernel):
            if name in own:
                out.append(own[name])
            elif name in self.values:
                out.append(self.values[name])
            else:
                raise KeyError(f"kernel {kernel.function_name!r} takes an argument {name!r} that the "
                               "argument table does not hold")
        return out

    def bind(self, kernel, **own):
        """Set every argument of kernel now and keep it bound: update() reaches it. own: values for
        this kernel alone (e.g. its parity), which update() leaves alone. Returns the kernel."""
        kernel.set_args(*self.args_for(kernel, **own))
        index = {name: k for k, name in enumerate(arg_names(kernel))}
        self._bound.append((kernel, index, frozenset(own)))
        return kernel

    def update(self, **changes):
        """Change table entries and set them on every bound kernel that takes them."""
        unknown = set(changes) - set(self.values)
        if unknown:
            raise KeyError(f"no kernel argument named {sorted(unknown)} in the table")
        self.values.update(changes)
        for kernel, index, own in self._bound:
            for name, value in changes.items():
                if name in index and name not in own:
                    kernel.set_arg(index[name], value)
