/* LD_PRELOAD shim for Debian's linux.uml 6.1 on hosts whose XSAVE area is larger than UML's (AVX-512, AMX).
 *
 * UML saves a guest process's FPU state with PTRACE_GETREGSET(NT_X86_XSTATE) into an 832-byte buffer (x87,
 * SSE, AVX) and restores it with PTRACE_SETREGSET. The host kernel accepts a SETREGSET only with its full XSAVE
 * size (11008 bytes with AMX) and fails with EFAULT otherwise, so every guest process dies at its first
 * context switch ("ptrace set fp regs failed, errno = 14"). This shim turns a short SETREGSET into: read the
 * task's full current state, overlay the bytes UML gave, write the full state back. The parts UML never saw
 * (AVX-512 upper halves and registers, AMX) keep the host task's values, so guest processes must not use them
 * across threads: uml.py tells glibc/numpy/OpenBLAS in the guest not to use AVX-512.
 * Built by uml.py with `cc -shared -fPIC`; used only for linux.uml. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <elf.h>
#include <stdarg.h>
#include <string.h>
#include <sys/ptrace.h>
#include <sys/types.h>
#include <sys/uio.h>

typedef long (*ptrace_fn)(int, pid_t, void *, void *);

long ptrace(enum __ptrace_request request, ...)
{
    static ptrace_fn real;
    static unsigned char full[65536] __attribute__((aligned(64)));
    va_list ap;
    va_start(ap, request);
    pid_t pid = va_arg(ap, pid_t);
    void *addr = va_arg(ap, void *);
    void *data = va_arg(ap, void *);
    va_end(ap);
    if (!real)
        real = (ptrace_fn)dlsym(RTLD_NEXT, "ptrace");
    if (request == PTRACE_SETREGSET && (long)addr == NT_X86_XSTATE) {
        struct iovec *iov = data;
        struct iovec fiov = {full, sizeof full};
        if (real(PTRACE_GETREGSET, pid, addr, &fiov) == 0 && iov->iov_len < fiov.iov_len) {
            memcpy(full, iov->iov_base, iov->iov_len);
            return real(PTRACE_SETREGSET, pid, addr, &fiov);
        }
    }
    return real(request, pid, addr, data);
}
