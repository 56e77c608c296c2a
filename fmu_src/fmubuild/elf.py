"""Reading x86_64 Linux shared objects (ELF64 little-endian): symbols, the
libraries they need and the symbol versions they need from them.

What ``objdump -T`` / ``objdump -p`` show, without binutils: the build checks
every Linux library it puts into an FMU against the platform floor
(:mod:`fmubuild.exportlib`) and finds pythonfmu's ``pyState`` for the FMI 2
shim's exit fix (:mod:`fmubuild.shim`).
"""
import struct

__all__ = ["symbol", "needed", "version_needs", "is_elf64"]

_SHT_SYMTAB, _SHT_DYNAMIC, _SHT_DYNSYM = 2, 6, 11
_SHT_GNU_VERNEED, _SHT_GNU_VERSYM = 0x6FFFFFFE, 0x6FFFFFFF
_DT_NEEDED = 1


def is_elf64(data: bytes) -> bool:
    """True for an ELF64 little-endian file."""
    return data[:4] == b"\x7fELF" and len(data) > 0x40 and data[4] == 2 and data[5] == 1


def _sections(data):
    """(type, offset, size, link, entsize) of every section header."""
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    out = []
    for i in range(shnum):
        _, typ, _, _, off, size, link, _, _, entsize = struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize)
        out.append((typ, off, size, link, entsize))
    return out


def _string(data, strtab, offset):
    start = strtab[1] + offset
    return data[start:data.index(b"\0", start)].decode("ascii", "replace")


def symbol(data: bytes, name: str):
    """(value, size) of a symbol in the ``.symtab`` of a shared object, or None
    (not ELF64, stripped, or no such symbol).

    Parameters
    ----------
    data : bytes
        The library's bytes.
    name : str
        The (mangled) symbol name.
    """
    if not is_elf64(data):
        return None
    sections = _sections(data)
    want = name.encode()
    for typ, off, size, link, entsize in sections:
        if typ != _SHT_SYMTAB:
            continue
        stroff = sections[link][1]
        for i in range(size // (entsize or 24)):
            st_name, _, _, _, st_value, st_size = struct.unpack_from("<IBBHQQ", data, off + i * (entsize or 24))
            end = data.index(b"\0", stroff + st_name)
            if data[stroff + st_name:end] == want:
                return st_value, st_size
    return None


def needed(data: bytes) -> list:
    """The DT_NEEDED entries (sonames) of a shared object, in order."""
    if not is_elf64(data):
        raise ValueError("not an ELF64 little-endian file")
    sections = _sections(data)
    out = []
    for typ, off, size, link, _ in sections:
        if typ != _SHT_DYNAMIC:
            continue
        for i in range(size // 16):
            tag, val = struct.unpack_from("<qQ", data, off + 16 * i)
            if tag == 0:
                break
            if tag == _DT_NEEDED:
                out.append(_string(data, sections[link], val))
    return out


def version_needs(data: bytes) -> dict:
    """The symbol versions a shared object needs: {(file, version): [undefined
    symbols bound to it]} from ``.gnu.version_r`` and ``.gnu.version``, e.g.
    ``{("libc.so.6", "GLIBC_2.2.5"): ["free", ...], ...}``.

    Parameters
    ----------
    data : bytes
        The library's bytes.
    """
    if not is_elf64(data):
        raise ValueError("not an ELF64 little-endian file")
    sections = _sections(data)
    by_index, out = {}, {}
    for typ, off, _, link, _ in sections:
        if typ != _SHT_GNU_VERNEED:
            continue
        strtab = sections[link]
        while True:
            _, cnt, vn_file, vn_aux, vn_next = struct.unpack_from("<HHIII", data, off)
            file = _string(data, strtab, vn_file)
            aux = off + vn_aux
            for _ in range(cnt):
                _, _, other, vna_name, vna_next = struct.unpack_from("<IHHII", data, aux)
                key = (file, _string(data, strtab, vna_name))
                by_index[other] = key
                out[key] = []
                aux += vna_next
            if not vn_next:
                break
            off += vn_next
    dynsym = next((s for s in sections if s[0] == _SHT_DYNSYM), None)
    versym = next((s for s in sections if s[0] == _SHT_GNU_VERSYM), None)
    if dynsym is not None and versym is not None:
        strtab = sections[dynsym[3]]
        entsize = dynsym[4] or 24
        for i in range(dynsym[2] // entsize):
            st_name, _, _, shndx, _, _ = struct.unpack_from("<IBBHQQ", data, dynsym[1] + i * entsize)
            ver, = struct.unpack_from("<H", data, versym[1] + 2 * i)
            key = by_index.get(ver & 0x7FFF)
            if key is not None and shndx == 0:
                out[key].append(_string(data, strtab, st_name))
    return out
