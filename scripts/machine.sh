# Sourced by the side-by-side scripts (crates/nenv-bench/scripts/vs_mitsuba.sh,
# crates/nenv-render/scripts/mitsuba_parity.sh): `machine` prints the line that goes beside every
# speed figure: the CPU's model with its family and model numbers (they tell the generation where
# a VM's name, "AMD EPYC", does not), the CPUs online and the vector width the kernels run at.
machine() {
  local model flags width
  model="$(grep -m1 '^model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//') (family $(grep -m1 '^cpu family' /proc/cpuinfo | cut -d: -f2 | tr -d ' '), model $(grep -m1 '^model[[:space:]]*:' /proc/cpuinfo | cut -d: -f2 | tr -d ' '))"
  flags="$(grep -m1 '^flags' /proc/cpuinfo)"
  case " $flags " in
    *" avx512f "*) width="AVX-512 (16 f32 lanes)" ;;
    *" avx2 "*) width="AVX2 (8 f32 lanes)" ;;
    *) width="SSE only (4 f32 lanes)" ;;
  esac
  echo "CPU: $model, $(nproc) CPUs online, vector width $width"
}
